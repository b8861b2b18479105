/* The platform's own timing floor, without Python: what any cycle thread on this machine can
 * at best achieve.  Built and run by bench/bench_platform.py (dev tool, not part of the product).
 *
 *   platform_floor sleep SECONDS CYCLE_US [fifo]
 *       absolute-deadline loop (clock_nanosleep TIMER_ABSTIME, timer slack 1 ns), skipping
 *       missed deadlines like drivers/cycle/cycler.py; prints one line per wake-up that missed at
 *       least one deadline ("miss T_NS LATE_NS CYCLES_MISSED"), then a summary line
 *       ("summary WAKES P50_NS P99_NS P999_NS MAX_NS MISSED STOPS CPU_NS").  STOPS counts the
 *       wake-ups that missed >= 3 deadlines (the drive layer's "> 2 consecutive" stop rule).
 *       SECONDS 0 = until SIGTERM/SIGINT (bench/bench_ratio.py runs it alongside a variant and
 *       stops it when the variant's window ends); the summary is printed either way.
 *   platform_floor busy SECONDS GAP_US
 *       a spinning clock reader; prints "gap T_NS GAP_NS" for every gap above GAP_US (the
 *       vCPU was taken away while running), then "summary GAPS MAX_GAP_NS".
 */
#define _GNU_SOURCE
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <time.h>

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1000000000LL + t.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}

static volatile sig_atomic_t stop_requested = 0;

static void on_stop(int sig) {
    (void)sig;
    stop_requested = 1;
}

static int run_sleep(long long secs, long long cycle_ns, int fifo) {
    prctl(PR_SET_TIMERSLACK, 1);
    if (fifo) {
        struct sched_param p = {.sched_priority = 80};
        if (sched_setscheduler(0, SCHED_FIFO, &p) != 0) perror("sched_setscheduler");
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_stop; /* no SA_RESTART: the sleep returns EINTR, the loop ends */
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    int until_signal = secs == 0;
    long long n = until_signal ? 1 << 16 : secs * 1000000000LL / cycle_ns, wakes = 0, missed = 0,
              stops = 0;
    long long *lat = malloc(sizeof(long long) * (size_t)n);
    if (!lat) return 1;
    long long next = now_ns() + cycle_ns, end = next + secs * 1000000000LL;
    while (!stop_requested && (until_signal || (next < end && wakes < n))) {
        if (wakes == n) { /* until_signal: grow */
            n *= 2;
            long long *grown = realloc(lat, sizeof(long long) * (size_t)n);
            if (!grown) break;
            lat = grown;
        }
        struct timespec t = {next / 1000000000LL, next % 1000000000LL};
        if (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) != 0 && stop_requested)
            break;
        long long now = now_ns(), late = now - next;
        if (late >= cycle_ns) {
            long long m = late / cycle_ns;
            missed += m;
            if (m >= 3) stops++;
            printf("miss %lld %lld %lld\n", now, late, m);
            next += m * cycle_ns;
            late -= m * cycle_ns;
        }
        lat[wakes++] = late;
        next += cycle_ns;
    }
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    long long cpu = (ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) * 1000000000LL +
                    (ru.ru_utime.tv_usec + ru.ru_stime.tv_usec) * 1000LL;
    if (wakes == 0) lat[wakes++] = 0;
    qsort(lat, (size_t)wakes, sizeof(long long), cmp);
    printf("summary %lld %lld %lld %lld %lld %lld %lld %lld\n", wakes, lat[wakes / 2],
           lat[wakes * 99 / 100], lat[wakes * 999 / 1000], lat[wakes - 1], missed, stops,
           cpu / (wakes ? wakes : 1));
    free(lat);
    return 0;
}

static int run_busy(long long secs, long long gap_ns) {
    long long start = now_ns(), end = start + secs * 1000000000LL, prev = start, gaps = 0, max = 0;
    for (;;) {
        long long now = now_ns(), g = now - prev;
        if (g > max) max = g;
        if (g > gap_ns) {
            gaps++;
            printf("gap %lld %lld\n", now, g);
        }
        prev = now;
        if (now > end) break;
    }
    printf("summary %lld %lld\n", gaps, max);
    return 0;
}

int main(int argc, char **argv) {
    if (argc >= 4 && strcmp(argv[1], "sleep") == 0)
        return run_sleep(atoll(argv[2]), atoll(argv[3]) * 1000LL, argc > 4 && strcmp(argv[4], "fifo") == 0);
    if (argc >= 4 && strcmp(argv[1], "busy") == 0)
        return run_busy(atoll(argv[2]), atoll(argv[3]) * 1000LL);
    fprintf(stderr, "usage: %s sleep SECONDS CYCLE_US [fifo] | busy SECONDS GAP_US\n", argv[0]);
    return 2;
}
