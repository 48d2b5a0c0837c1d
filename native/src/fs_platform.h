/* Portable threads and a clock for the core: a parallel-for over work items, POSIX or Windows.
 * Nothing else in the core calls an operating-system API. */
#ifndef FS_PLATFORM_H
#define FS_PLATFORM_H

typedef void (*FsWorkFn)(void *context, int item, int thread);

/* Runs fn(context, item, thread) for item in [0, n_items) on up to n_threads threads;
 * items are handed out in order from a shared counter. Returns 0, or -1 if no thread
 * could be started (the work is then done on the calling thread). */
int fs_parallel_for(int n_items, int n_threads, FsWorkFn fn, void *context);
int fs_cpu_count(void);

/* One function on a thread of its own, for a caller that must stay responsive (the
 * binding polls Python's cancel callback while a pass runs). */
typedef struct FsTask FsTask;
/* Starts fn(context, 0, 0) on a new thread; NULL if no thread could be started. */
FsTask *fs_task_start(FsWorkFn fn, void *context);
/* Waits up to `seconds` for the task: 1 when it has finished (the task is then freed and
 * must not be used again), 0 if it is still running. */
int fs_task_wait(FsTask *task, double seconds);
/* A monotonic clock in seconds (for the per-pixel cost map). */
double fs_seconds(void);

/* The few atomics the core needs (the voxel cache's per-voxel state, its counters). */
#ifdef _WIN32
#include <windows.h>
static inline int fs_atomic_load(volatile long *p) { return (int)InterlockedCompareExchange(p, 0, 0); }
static inline void fs_atomic_store(volatile long *p, long v) { InterlockedExchange(p, v); }
static inline int fs_atomic_cas(volatile long *p, long expected, long desired) {
    return InterlockedCompareExchange(p, desired, expected) == expected;
}
static inline void fs_atomic_add64(volatile long long *p, long long v) { InterlockedExchangeAdd64(p, v); }
#else
static inline int fs_atomic_load(volatile long *p) { return (int)__atomic_load_n(p, __ATOMIC_ACQUIRE); }
static inline void fs_atomic_store(volatile long *p, long v) { __atomic_store_n(p, v, __ATOMIC_RELEASE); }
static inline int fs_atomic_cas(volatile long *p, long expected, long desired) {
    return __atomic_compare_exchange_n(p, &expected, desired, 0, __ATOMIC_ACQ_REL, __ATOMIC_ACQUIRE);
}
static inline void fs_atomic_add64(volatile long long *p, long long v) { __atomic_fetch_add(p, v, __ATOMIC_RELAXED); }
#endif

#endif
