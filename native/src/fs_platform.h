/* Portable threads for the core: a parallel-for over work items, POSIX or Windows.
 * Nothing else in the core calls an operating-system API. */
#ifndef FS_PLATFORM_H
#define FS_PLATFORM_H

typedef void (*FsWorkFn)(void *context, int item, int thread);

/* Runs fn(context, item, thread) for item in [0, n_items) on up to n_threads threads;
 * items are handed out in order from a shared counter. Returns 0, or -1 if no thread
 * could be started (the work is then done on the calling thread). */
int fs_parallel_for(int n_items, int n_threads, FsWorkFn fn, void *context);
int fs_cpu_count(void);

#endif
