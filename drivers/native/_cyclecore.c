/* The cycle thread's steady-stream cycles without the Python interpreter (drivers/native/__init__.py).
 *
 * One call, mc_run(), runs up to st[S_MAX_CYCLES] cycles of a running stream exactly as
 * drivers/cycle/cycler.py does them in Python — absolute sleep, SYNC, one RPDO1 per drive with the
 * next planned row, the host heartbeat when due, a non-blocking drain, the TPDO1/heartbeat
 * bookkeeping and the stop checks — and hands the cycle back to Python the moment anything
 * else happens (a missed deadline, a send that fails, a frame other than TPDO1 with an
 * unchanged statusword or an OPERATIONAL heartbeat, a check that trips, a queued frame or a
 * request from another thread, the end of the plan). ctypes releases the GIL around the call,
 * so these cycles neither wait for the GIL nor run bytecode on caches the sleep left cold.
 *
 * Everything is passed in caller-owned arrays (no allocation, no global state): st (int64
 * state, S_* slots of _cyclecore.h), ax (int64 per drive, AX_STRIDE each, A_* slots),
 * targets (int64 rows × drives), wall (double, RING SYNC wall times [s, CLOCK_REALTIME]),
 * lat (int64 lateness [µs] of each cycle run), rx (RX_RECORD bytes per frame handed back),
 * tx (the prebuilt 16-byte SYNC and heartbeat frames).
 *
 * Transports: MODE_RAW — a bound CAN_RAW socket (struct can_frame; one sendmmsg per cycle,
 * recvmmsg batches; receive time from the SO_TIMESTAMPNS/SO_TIMESTAMP control message python-can
 * enables, else the clock); MODE_WIRE — two in-memory rings in front of a simulated bus
 * (drivers/transport/wire.py; st[S_TXRING], st[S_RXRING] hold their addresses): records of the 16-byte
 * can_frame and its time on the wire [s, double] both ways (struct mc_record; sent: the
 * cycle's SYNC time), and one eventfd write a cycle (st[S_DOORBELL]) that wakes the bridge.
 * Linux only.
 *
 * Every index, size and constant shared with Python is in _cyclecore.h; _cyclecore_module.c
 * exports them (mc_layout) with the ABI version, and drivers/native/__init__.py refuses a library whose
 * table differs from that header. Another thread touches only st[S_KICK] (mc_kick) and the rings'
 * head and tail (mc_ring_*): C11 atomics, below.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <stdatomic.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <time.h>
#include <unistd.h>

#include "_cyclecore.h"

#define CAN_EFF_FLAG 0x80000000u
#define CAN_RTR_FLAG 0x40000000u
#define CAN_ERR_FLAG 0x20000000u

/* --- the values other threads share: C11 atomics on the int64 slots -----------------------
 * st[S_KICK] (any thread adds, mc_run reads) and a ring's head and tail (one producer, one
 * consumer) live in numpy int64 arrays; they are accessed as atomic int64 here and only here. */
_Static_assert(sizeof(_Atomic int64_t) == sizeof(int64_t), "atomic int64 is a plain int64");
_Static_assert(ATOMIC_LLONG_LOCK_FREE == 2, "atomic int64 without a lock");

static int64_t load_acquire(int64_t *slot) {
    return atomic_load_explicit((_Atomic int64_t *)slot, memory_order_acquire);
}

static int64_t load_relaxed(int64_t *slot) {
    return atomic_load_explicit((_Atomic int64_t *)slot, memory_order_relaxed);
}

static void store_release(int64_t *slot, int64_t value) {
    atomic_store_explicit((_Atomic int64_t *)slot, value, memory_order_release);
}

/* Make a running mc_run hand back after its current cycle (any thread). */
void mc_kick(int64_t *st) {
    atomic_fetch_add_explicit((_Atomic int64_t *)&st[S_KICK], 1, memory_order_release);
}

/* Before a call to mc_run (its thread): a kick from here on hands back. Returns the count. */
int64_t mc_arm(int64_t *st) {
    int64_t seen = load_acquire(&st[S_KICK]);
    st[S_KICK_SEEN] = seen;
    return seen;
}

static int kicked(int64_t *st) {
    return load_acquire(&st[S_KICK]) != st[S_KICK_SEEN];
}

static int64_t mono_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static int64_t cpu_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static double wall_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_REALTIME, &t);
    return (double)t.tv_sec + t.tv_nsec * 1e-9;
}

static void sleep_until(int64_t deadline) {
    struct timespec t = { deadline / 1000000000, deadline % 1000000000 };
    if (mono_ns() >= deadline)
        return;
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) == EINTR)
        ;
}

/* --- rings: the wire of a simulated bus (drivers/transport/wire.py) -------------------------------
 * int64 header (RG_*), then capacity records. One producer at a time (the cycle thread for tx;
 * the Python side serialises its rx producers with a lock), one consumer; head and tail only
 * grow, each published with a release store after its record is written or read. */
int64_t mc_ring_push(int64_t *ring, const uint8_t *rec) {
    int64_t h = load_relaxed(&ring[RG_HEAD]); /* the producer's own */
    int64_t t = load_acquire(&ring[RG_TAIL]);
    if (h - t >= ring[RG_CAP])
        return 0;
    memcpy((uint8_t *)(ring + RG_HDR) + (h % ring[RG_CAP]) * ring[RG_REC], rec, (size_t)ring[RG_REC]);
    store_release(&ring[RG_HEAD], h + 1);
    return 1;
}

int64_t mc_ring_pop(int64_t *ring, uint8_t *out) {
    int64_t t = load_relaxed(&ring[RG_TAIL]); /* the consumer's own */
    int64_t h = load_acquire(&ring[RG_HEAD]);
    if (t >= h)
        return 0;
    memcpy(out, (uint8_t *)(ring + RG_HDR) + (t % ring[RG_CAP]) * ring[RG_REC], (size_t)ring[RG_REC]);
    store_release(&ring[RG_TAIL], t + 1);
    return 1;
}

/* Records in the ring (any thread: a moment's count). */
int64_t mc_ring_len(int64_t *ring) {
    int64_t t = load_acquire(&ring[RG_TAIL]);
    return load_acquire(&ring[RG_HEAD]) - t;
}

/* Send one 16-byte frame; ENOBUFS retried after 50 µs until budget_end (at least once), as
 * Cycler._send does. 0 = sent, -1 = not sent (counted in S_FAILURES). */
static int send_frame(int64_t *st, const uint8_t *frame, int64_t budget_end, double ts) {
    int retried = 0;
    if (st[S_MODE] == MODE_WIRE) { /* a full ring is a full transmit buffer: not sent */
        uint8_t rec[RX_RECORD];
        memcpy(rec, frame, FRAME);
        memcpy(rec + FRAME, &ts, sizeof ts); /* when it went on the wire, as a bus stamps it */
        if (mc_ring_push((int64_t *)(intptr_t)st[S_TXRING], rec))
            return 0;
        st[S_FAILURES] += 1;
        return -1;
    }
    for (;;) {
        ssize_t n = send((int)st[S_FD], frame, FRAME, MSG_DONTWAIT);
        if (n == FRAME)
            return 0;
        if (n >= 0 || errno != ENOBUFS) {
            st[S_FAILURES] += 1;
            return -1;
        }
        st[S_ENOBUFS] += 1;
        if (retried && mono_ns() >= budget_end) {
            st[S_FAILURES] += 1;
            return -1;
        }
        retried = 1;
        sleep_until(mono_ns() + 50000);
    }
}

/* Drain every pending frame into rx (RX_RECORD bytes each), one recvmmsg per batch. Returns the
 * count; *err = 1 when the socket reported an error other than "nothing pending". */
#define BATCH 32
static int64_t recv_all(int64_t *st, uint8_t *rx, int *err) {
    int fd = (int)st[S_FD];
    int wire = st[S_MODE] == MODE_WIRE;
    int64_t n = 0;
    *err = 0;
    if (wire) {
        int64_t *ring = (int64_t *)(intptr_t)st[S_RXRING];
        while (n < MAX_RX && mc_ring_pop(ring, rx + n * RX_RECORD))
            n++;
        return n;
    }
    while (n < MAX_RX) {
        struct mmsghdr mm[BATCH];
        struct iovec iov[BATCH];
        union { char buf[CMSG_SPACE(sizeof(struct timespec)) * 2]; struct cmsghdr align; } ctl[BATCH];
        int want = (int)(MAX_RX - n < BATCH ? MAX_RX - n : BATCH);
        memset(mm, 0, sizeof(mm[0]) * want);
        for (int i = 0; i < want; i++) {
            iov[i].iov_base = rx + (n + i) * RX_RECORD;
            iov[i].iov_len = wire ? RX_RECORD : FRAME;
            mm[i].msg_hdr.msg_iov = &iov[i];
            mm[i].msg_hdr.msg_iovlen = 1;
            if (!wire) {
                mm[i].msg_hdr.msg_control = ctl[i].buf;
                mm[i].msg_hdr.msg_controllen = sizeof ctl[i].buf;
            }
        }
        int got = recvmmsg(fd, mm, (unsigned)want, MSG_DONTWAIT, NULL);
        if (got < 0) {
            if (errno != EAGAIN && errno != EWOULDBLOCK)
                *err = 1;
            return n;
        }
        for (int i = 0; i < got; i++) {
            uint8_t *rec = rx + (n + i) * RX_RECORD;
            if (mm[i].msg_len != (wire ? RX_RECORD : (unsigned)FRAME)) {
                *err = 1; /* a CAN FD frame on a classic socket, or a torn record: Python's */
                return n + i;
            }
            if (wire)
                continue;
            double ts = -1.0;
            struct msghdr *mh = &mm[i].msg_hdr;
            for (struct cmsghdr *c = CMSG_FIRSTHDR(mh); c != NULL; c = CMSG_NXTHDR(mh, c)) {
                if (c->cmsg_level != SOL_SOCKET)
                    continue;
                if (c->cmsg_type == SCM_TIMESTAMPNS) {
                    struct timespec t;
                    memcpy(&t, CMSG_DATA(c), sizeof t);
                    ts = (double)t.tv_sec + t.tv_nsec * 1e-9;
                } else if (c->cmsg_type == SCM_TIMESTAMP) {
                    struct timeval t;
                    memcpy(&t, CMSG_DATA(c), sizeof t);
                    ts = (double)t.tv_sec + t.tv_usec * 1e-6;
                }
            }
            if (ts < 0)
                ts = wall_s();
            memcpy(rec + FRAME, &ts, sizeof ts);
        }
        n += got;
        if (got < want)
            return n;
    }
    return n;
}

/* Send frames[0..count) (16 bytes each) with one sendmmsg; what it leaves goes one by one
 * through send_frame (ENOBUFS retried, failures counted). Returns 0 when the first frame (the
 * SYNC) could not be sent — then nothing else was — else count. */
static int64_t send_all(int64_t *st, const uint8_t *frames, int64_t count, int64_t budget_end,
                        double ts) {
    struct mmsghdr mm[BATCH];
    struct iovec iov[BATCH];
    if (count > BATCH)
        count = BATCH;
    if (st[S_MODE] == MODE_WIRE) {
        if (send_frame(st, frames, budget_end, ts) != 0)
            return 0;
        for (int64_t i = 1; i < count; i++)
            send_frame(st, frames + FRAME * i, budget_end, ts);
        return count;
    }
    memset(mm, 0, sizeof(mm[0]) * count);
    for (int64_t i = 0; i < count; i++) {
        iov[i].iov_base = (void *)(frames + FRAME * i);
        iov[i].iov_len = FRAME;
        mm[i].msg_hdr.msg_iov = &iov[i];
        mm[i].msg_hdr.msg_iovlen = 1;
    }
    int sent = sendmmsg((int)st[S_FD], mm, (unsigned)count, MSG_DONTWAIT);
    if (sent <= 0) { /* the first frame (the SYNC) alone decides whether the rest may follow */
        if (send_frame(st, frames, budget_end, ts) != 0)
            return 0;
        sent = 1;
    }
    for (int64_t i = sent; i < count; i++)
        send_frame(st, frames + FRAME * i, budget_end, ts);
    return count;
}

static uint32_t rd_u32(const uint8_t *p) { uint32_t v; memcpy(&v, p, 4); return v; }

/* Is this received frame one the fast path applies itself? A TPDO1 that still says Operation
 * Enabled (mask 0x6F = 0x27; bits 10 "target reached", 12, 7 ... may change), an OPERATIONAL
 * heartbeat from a drive already known OPERATIONAL, a frame the Python cycle ignores too. */
static int fast_frame(const int64_t *st, const int64_t *ax, const uint8_t *rec) {
    uint32_t id = rd_u32(rec);
    uint8_t len = rec[4];
    if (id & (CAN_RTR_FLAG | CAN_ERR_FLAG))
        return 0;
    if (id & CAN_EFF_FLAG)
        return 1; /* extended frames: the cycle thread ignores them */
    for (int64_t i = 0; i < st[S_NAX]; i++) {
        const int64_t *a = ax + i * AX_STRIDE;
        uint32_t node = (uint32_t)a[A_NODE];
        if (id == 0x180u + node)
            return len == 6 && (rec[8] & 0x6F) == 0x27; /* still Operation Enabled */
        if (id == 0x700u + node)
            return len == 1 && rec[8] == 0x05 && a[A_HB_OP];
        if (id == 0x80u + node || id == 0x580u + node)
            return 0; /* EMCY, SDO answer: Python's */
    }
    return 1; /* not from one of our drives: ignored there too */
}

static void apply_frame(const int64_t *st, int64_t *ax, const double *wall, const uint8_t *rec,
                        int64_t now) {
    uint32_t id = rd_u32(rec);
    int64_t s = st[S_SYNC];
    for (int64_t i = 0; i < st[S_NAX]; i++) {
        int64_t *a = ax + i * AX_STRIDE;
        if (id == 0x180u + (uint32_t)a[A_NODE]) {
            int32_t actual;
            double ts;
            memcpy(&actual, rec + 10, 4);
            memcpy(&ts, rec + FRAME, sizeof ts);
            a[A_SW] = rec[8] | rec[9] << 8; /* other bits than the state's may change */
            a[A_ACTUAL] = actual;
            int64_t answered = s - RING + 1;
            for (int back = 0; back < 3; back++) {
                if (s - back >= 0 && ts >= wall[(s - back) % RING]) {
                    answered = s - back;
                    break;
                }
            }
            if (answered >= a[A_TPDO_SYNC]) {
                a[A_TPDO_SYNC] = answered;
                a[A_FE] = answered >= 0 ? a[A_RING + answered % RING] - actual : 0;
            }
            a[A_TPDO_RX] += 1;
            return;
        }
        if (id == 0x700u + (uint32_t)a[A_NODE]) {
            a[A_HB_NS] = now;
            return;
        }
    }
}

/* The stop checks of Cycler._check for a running stream of enabled drives: 1 = one trips. */
static int check_trips(const int64_t *st, const int64_t *ax, int64_t now) {
    int64_t s = st[S_SYNC];
    for (int64_t i = 0; i < st[S_NAX]; i++) {
        const int64_t *a = ax + i * AX_STRIDE;
        if (s - a[A_TPDO_SYNC] > st[S_TPDO_TIMEOUT])
            return 1;
        if (a[A_HB_NS] && now - a[A_HB_NS] > st[S_HB_LIMIT_NS])
            return 1;
        int64_t fe = a[A_FE] < 0 ? -a[A_FE] : a[A_FE];
        if (fe > a[A_WINDOW])
            return 1;
    }
    return 0;
}

static int64_t finish(int64_t *st, int64_t reason) {
    st[S_REASON] = reason;
    return reason;
}

int64_t mc_run(int64_t *st, int64_t *ax, const int64_t *targets, double *wall, int64_t *lat,
               uint8_t *rx, const uint8_t *tx) {
    const int64_t cyc = st[S_CYCLE_NS], nax = st[S_NAX];
    if (cyc <= 0 || nax <= 0 || nax > MAX_AXES || (st[S_MODE] != MODE_RAW && st[S_MODE] != MODE_WIRE))
        return finish(st, R_BADARG);
    st[S_NRX] = 0;
    st[S_NLAT] = 0;
    st[S_SYNC_FAILED] = 0;
    for (int64_t done = 0;; done++) {
        if (kicked(st))
            return finish(st, R_KICK);
        if (done >= st[S_MAX_CYCLES])
            return finish(st, R_BUDGET);
        if (st[S_U] >= st[S_NROWS] - 1)
            return finish(st, R_END);
        int64_t next = st[S_NEXT_NS];
        sleep_until(next);
        int64_t now = mono_ns();
        int64_t late = now - next;
        st[S_NOW] = now;
        st[S_LATE] = late;
        if (late >= cyc)
            return finish(st, R_MISS);
        /* a request came while it slept (hold, override, a queued frame): Python runs this
         * cycle from its start, so the request shapes this cycle's row, not the next one's */
        if (kicked(st))
            return finish(st, R_WOKE_KICKED);
        st[S_T0] = st[S_MEASURE] ? cpu_ns() : 0;
        int64_t budget_end = now + st[S_HALF_NS];
        /* SYNC, one RPDO1 per drive (controlword + the next planned row, applied at SYNC s + 1),
         * the host heartbeat when due: one sendmmsg */
        uint8_t frames[FRAME * (MAX_AXES + 2)];
        int64_t nf = 0;
        memcpy(frames, tx, FRAME);
        nf = 1;
        int64_t s = st[S_SYNC] + 1;
        const int64_t *row = targets + st[S_U] * nax;
        for (int64_t i = 0; i < nax; i++, nf++) {
            const int64_t *a = ax + i * AX_STRIDE;
            uint8_t *f = frames + FRAME * nf;
            uint32_t cob = 0x200u + (uint32_t)a[A_NODE];
            uint16_t cw = (uint16_t)a[A_CW];
            int32_t t32 = (int32_t)row[i];
            memset(f, 0, FRAME);
            memcpy(f, &cob, 4);
            f[4] = 6;
            memcpy(f + 8, &cw, 2);
            memcpy(f + 10, &t32, 4);
        }
        int hb = now >= st[S_NEXT_HB];
        if (hb) {
            memcpy(frames + FRAME * nf, tx + FRAME, FRAME);
            nf++;
        }
        double w = wall_s();
        int64_t failures = st[S_FAILURES];
        if (send_all(st, frames, nf, budget_end, w) == 0) {
            /* no SYNC went out: nothing of this cycle happened; Python's own attempt counts */
            st[S_FAILURES] = failures;
            st[S_SYNC_FAILED] = 1;
            return finish(st, R_REDO);
        }
        lat[st[S_NLAT]++] = late / 1000;
        st[S_SYNC] = s;
        wall[s % RING] = w;
        for (int64_t i = 0; i < nax; i++)
            ax[i * AX_STRIDE + A_RING + (s + 1) % RING] = row[i];
        st[S_U] += 1;
        st[S_SENT] += 1;
        if (hb)
            st[S_NEXT_HB] = now + st[S_HB_PERIOD_NS];
        if (st[S_MODE] == MODE_WIRE && st[S_DOORBELL] >= 0) { /* wake the wire's bridge */
            uint64_t one = 1;
            if (write((int)st[S_DOORBELL], &one, sizeof one) < 0) { /* full counter: awake */ }
        }
        if (st[S_FAILURES] != failures || kicked(st))
            return finish(st, R_AFTER_SEND);
        /* drain: every pending frame into rx; applied here only if all are fast-path frames */
        int err = 0;
        int64_t nrx = recv_all(st, rx, &err);
        int all_fast = !err && nrx < MAX_RX;
        for (int64_t k = 0; all_fast && k < nrx; k++)
            if (!fast_frame(st, ax, rx + k * RX_RECORD))
                all_fast = 0;
        if (!all_fast) {
            st[S_NRX] = nrx;
            return finish(st, R_RX);
        }
        int64_t tnow = mono_ns();
        for (int64_t k = 0; k < nrx; k++)
            apply_frame(st, ax, wall, rx + k * RX_RECORD, tnow);
        if (check_trips(st, ax, mono_ns()))
            return finish(st, R_CHECK);
        /* the stream's acknowledged row (Cycler._after_stream_cycle, before the final row) */
        int64_t acked = INT64_MAX;
        for (int64_t i = 0; i < nax; i++)
            if (ax[i * AX_STRIDE + A_TPDO_SYNC] < acked)
                acked = ax[i * AX_STRIDE + A_TPDO_SYNC];
        acked -= st[S_SYNC0];
        if (acked > st[S_SENT] - 1)
            acked = st[S_SENT] - 1;
        if (acked > st[S_ACKED])
            st[S_ACKED] = acked;
        if (st[S_MEASURE]) {
            st[S_WORK_NS] += cpu_ns() - st[S_T0];
            st[S_WORK_CYCLES] += 1;
        }
        st[S_NEXT_NS] = next + cyc;
    }
}
