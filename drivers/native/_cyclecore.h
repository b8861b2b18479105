/* The native cycle core's boundary with Python: every slot index, size and constant that
 * drivers/native/_cyclecore.c and drivers/native/__init__.py share, in one place.
 *
 * Both sides read this file. The C core compiles it; drivers/native/__init__.py parses it when it is
 * imported (the lists below, nothing else) and compares it with the table the built library
 * exports (mc_abi_version, mc_layout), so a library built from another version of this file is
 * refused and the Python cycle runs instead. Rules for editing:
 *
 * - Change MC_ABI_VERSION whenever the meaning of a slot or of a call changes without the table
 *   changing (a new unit, a new rule for a value): the table catches moved, added and removed
 *   entries by itself.
 * - Entries are X(NAME, VALUE) with VALUE an integer literal or an earlier constant's NAME.
 * - A slot list gives each slot the index after the previous one's, VALUE slots wide; its last
 *   entry, 0 wide, is the list's length.
 */
#ifndef MOLDCLEAN_CYCLECORE_H
#define MOLDCLEAN_CYCLECORE_H

#include <stdint.h>

#define MC_ABI_VERSION 1

/* sizes, transport modes, why mc_run returned (R_*) */
#define MC_CONSTANTS(X) \
    X(RING, 8)          /* set-points kept per drive, SYNC wall times kept */ \
    X(FRAME, 16)        /* struct can_frame */ \
    X(RX_RECORD, 24)    /* struct mc_record: the frame + its time on the wire [s] */ \
    X(MAX_RX, 256)      /* records one drain hands back */ \
    X(MAX_CYCLES, 64)   /* cycles one mc_run call runs at most */ \
    X(MAX_AXES, 16) \
    X(MODE_RAW, 1)      /* st[S_FD]: a bound CAN_RAW socket */ \
    X(MODE_WIRE, 2)     /* st[S_TXRING], st[S_RXRING]: the rings of drivers/transport/wire.py */ \
    X(R_BUDGET, 1)      /* st[S_MAX_CYCLES] cycles done */ \
    X(R_KICK, 2)        /* kicked (mc_kick) before the next sleep */ \
    X(R_MISS, 3)        /* woke a cycle or more late */ \
    X(R_REDO, 4)        /* the SYNC could not be sent: nothing of the cycle happened */ \
    X(R_AFTER_SEND, 5)  /* a send failed or a kick came: frames out, Python finishes */ \
    X(R_RX, 6)          /* a frame the core does not apply itself: in rx, Python finishes */ \
    X(R_CHECK, 7)       /* a stop check tripped: Python finishes */ \
    X(R_END, 8)         /* the next row would be the plan's last */ \
    X(R_BADARG, 9)      /* refused its arguments */ \
    X(R_WOKE_KICKED, 10) /* kicked during the sleep: nothing of the cycle happened; Python runs it */

/* st: the int64 state of one cycle thread's core */
#define MC_STATE_SLOTS(X) \
    X(S_MODE, 1) X(S_FD, 1) X(S_CYCLE_NS, 1) X(S_NAX, 1) X(S_TPDO_TIMEOUT, 1) \
    X(S_HB_LIMIT_NS, 1) X(S_HB_PERIOD_NS, 1) X(S_MAX_CYCLES, 1) X(S_NROWS, 1) \
    X(S_MEASURE, 1) X(S_HALF_NS, 1) \
    X(S_NEXT_NS, 1) X(S_SYNC, 1) X(S_U, 1) X(S_SYNC0, 1) X(S_NEXT_HB, 1) X(S_ACKED, 1) \
    X(S_KICK, 1)        /* any thread: atomic, through mc_kick only */ \
    X(S_KICK_SEEN, 1)   /* the kick count mc_arm saw */ \
    X(S_REASON, 1) X(S_NOW, 1) X(S_LATE, 1) X(S_T0, 1) X(S_NRX, 1) X(S_NLAT, 1) \
    X(S_WORK_NS, 1) X(S_WORK_CYCLES, 1) X(S_ENOBUFS, 1) X(S_FAILURES, 1) \
    X(S_SYNC_FAILED, 1) X(S_SENT, 1) X(S_TXRING, 1) X(S_RXRING, 1) X(S_DOORBELL, 1) \
    X(S_LEN, 0)

/* ax: int64 per drive, AX_STRIDE each; A_RING holds the last RING set-points */
#define MC_AXIS_SLOTS(X) \
    X(A_NODE, 1) X(A_CW, 1) X(A_SW, 1) X(A_ACTUAL, 1) X(A_TPDO_SYNC, 1) X(A_FE, 1) \
    X(A_WINDOW, 1) X(A_HB_NS, 1) X(A_TPDO_RX, 1) X(A_HB_OP, 1) X(A_RING, RING) \
    X(AX_STRIDE, 0)

/* a ring's int64 header, then its records: head and tail only grow, atomic (mc_ring_*) */
#define MC_RING_SLOTS(X) \
    X(RG_HEAD, 1) X(RG_TAIL, 1) X(RG_CAP, 1) X(RG_REC, 1) \
    X(RG_HDR, 0)

#define MC_CONST_ENUM_(name, value) name = (value),
#define MC_SLOT_ENUM_(name, width) name, name##_LAST_ = name + (width) - 1,
enum { MC_CONSTANTS(MC_CONST_ENUM_) };
enum mc_state_slot { MC_STATE_SLOTS(MC_SLOT_ENUM_) };
enum mc_axis_slot { MC_AXIS_SLOTS(MC_SLOT_ENUM_) };
enum mc_ring_slot { MC_RING_SLOTS(MC_SLOT_ENUM_) };

/* one received (rx) or sent (wire tx) frame */
struct mc_record {
    uint8_t frame[FRAME];
    double time; /* [s, CLOCK_REALTIME] */
};
_Static_assert(sizeof(struct mc_record) == RX_RECORD, "RX_RECORD is struct mc_record's size");

/* one row of the table mc_layout() returns: every name above with its value */
struct mc_entry {
    const char *name; /* NULL ends the table */
    int64_t value;
};

int64_t mc_abi_version(void);
const struct mc_entry *mc_layout(void);
int64_t mc_run(int64_t *st, int64_t *ax, const int64_t *targets, double *wall, int64_t *lat,
               uint8_t *rx, const uint8_t *tx);
void mc_kick(int64_t *st);
int64_t mc_arm(int64_t *st);
int64_t mc_ring_push(int64_t *ring, const uint8_t *rec);
int64_t mc_ring_pop(int64_t *ring, uint8_t *out);
int64_t mc_ring_len(int64_t *ring);

#endif
