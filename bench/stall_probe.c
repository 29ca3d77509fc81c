/* A machine-stall probe for bench/rig_bench.py --probe.
 *
 * One thread per CPU, each pinned to its CPU, wakes every 1 ms on absolute CLOCK_MONOTONIC
 * deadlines (run it under SCHED_FIFO) and prints "<cpu> <monotonic ns> <ms late>" for every
 * wake-up later than the threshold. Being C, real-time and alone in its process, it has no
 * GIL or collector to wait for: a late wake-up means that CPU (a virtual CPU, here) was not
 * running at all. A Python process stalls whenever the CPU of its GIL holder does.
 *
 *     stall_probe SECONDS [THRESHOLD_MS]
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

static double seconds = 60.0, threshold_ms = 3.0;
static pthread_mutex_t out_lock = PTHREAD_MUTEX_INITIALIZER;

static long long ns(const struct timespec *t) { return t->tv_sec * 1000000000LL + t->tv_nsec; }

static void *probe(void *arg) {
    long cpu = (long)arg;
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    pthread_setaffinity_np(pthread_self(), sizeof set, &set);
    struct timespec next, now;
    clock_gettime(CLOCK_MONOTONIC, &next);
    long long end = ns(&next) + (long long)(seconds * 1e9);
    for (;;) {
        next.tv_nsec += 1000000;
        if (next.tv_nsec >= 1000000000) {
            next.tv_nsec -= 1000000000;
            next.tv_sec++;
        }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        clock_gettime(CLOCK_MONOTONIC, &now);
        double late_ms = (ns(&now) - ns(&next)) / 1e6;
        if (late_ms > threshold_ms) {
            pthread_mutex_lock(&out_lock);
            printf("%ld %lld %.2f\n", cpu, ns(&now), late_ms);
            fflush(stdout);
            pthread_mutex_unlock(&out_lock);
            next = now; /* measure each stall once, not the catch-up */
        }
        if (ns(&now) > end) return NULL;
    }
}

int main(int argc, char **argv) {
    if (argc > 1) seconds = atof(argv[1]);
    if (argc > 2) threshold_ms = atof(argv[2]);
    long cpus = sysconf(_SC_NPROCESSORS_ONLN);
    pthread_t threads[256];
    for (long cpu = 0; cpu < cpus && cpu < 256; cpu++)
        pthread_create(&threads[cpu], NULL, probe, (void *)cpu);
    for (long cpu = 0; cpu < cpus && cpu < 256; cpu++) pthread_join(threads[cpu], NULL);
    return 0;
}
