/* Threads behind fs_parallel_for (pthreads on POSIX, Win32 threads on Windows) and a clock. */
#ifndef _WIN32
#define _POSIX_C_SOURCE 200809L /* clock_gettime under -std=c11 */
#endif
#include "fs_platform.h"

#include <stdlib.h>

#ifdef _WIN32
#include <windows.h>
typedef HANDLE FsThread;
#else
#include <pthread.h>
#include <time.h>
#include <unistd.h>
typedef pthread_t FsThread;
#endif

typedef struct {
    FsWorkFn fn;
    void *context;
    int n_items;
    volatile long next;
} FsQueue;

typedef struct {
    FsQueue *queue;
    int thread;
} FsWorker;

static long fs_fetch_add(volatile long *value) {
#ifdef _WIN32
    return InterlockedIncrement((volatile LONG *)value) - 1;
#else
    return __atomic_fetch_add(value, 1, __ATOMIC_RELAXED);
#endif
}

static void fs_work(FsWorker *w) {
    for (;;) {
        long item = fs_fetch_add(&w->queue->next);
        if (item >= w->queue->n_items) break;
        w->queue->fn(w->queue->context, (int)item, w->thread);
    }
}

#ifdef _WIN32
static DWORD WINAPI fs_thread_main(LPVOID arg) { fs_work((FsWorker *)arg); return 0; }
#else
static void *fs_thread_main(void *arg) { fs_work((FsWorker *)arg); return NULL; }
#endif

int fs_cpu_count(void) {
#ifdef _WIN32
    SYSTEM_INFO info;
    GetSystemInfo(&info);
    return (int)info.dwNumberOfProcessors;
#else
    long n = sysconf(_SC_NPROCESSORS_ONLN);
    return n > 0 ? (int)n : 1;
#endif
}

double fs_seconds(void) {
#ifdef _WIN32
    LARGE_INTEGER count, frequency;
    QueryPerformanceCounter(&count);
    QueryPerformanceFrequency(&frequency);
    return (double)count.QuadPart / (double)frequency.QuadPart;
#else
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
}

struct FsTask {
    FsWorkFn fn;
    void *context;
    volatile long done;
    FsThread thread;
};

static void fs_task_run(FsTask *task) {
    task->fn(task->context, 0, 0);
#ifdef _WIN32
    InterlockedExchange((volatile LONG *)&task->done, 1);
#else
    __atomic_store_n(&task->done, 1, __ATOMIC_RELEASE);
#endif
}

#ifdef _WIN32
static DWORD WINAPI fs_task_main(LPVOID arg) { fs_task_run((FsTask *)arg); return 0; }
#else
static void *fs_task_main(void *arg) { fs_task_run((FsTask *)arg); return NULL; }
#endif

FsTask *fs_task_start(FsWorkFn fn, void *context) {
    FsTask *task = (FsTask *)calloc(1, sizeof(FsTask));
    if (!task) return NULL;
    task->fn = fn;
    task->context = context;
#ifdef _WIN32
    task->thread = CreateThread(NULL, 0, fs_task_main, task, 0, NULL);
    if (!task->thread) { free(task); return NULL; }
#else
    if (pthread_create(&task->thread, NULL, fs_task_main, task) != 0) { free(task); return NULL; }
#endif
    return task;
}

int fs_task_wait(FsTask *task, double seconds) {
#ifdef _WIN32
    DWORD ms = seconds > 0 ? (DWORD)(seconds * 1000.0) : 0;
    if (WaitForSingleObject(task->thread, ms) != WAIT_OBJECT_0) return 0;
    CloseHandle(task->thread);
#else
    /* Polled in 2 ms sleeps: portable (no timed join), and far below the 0.1 s a cancel
     * may take. */
    double end = fs_seconds() + seconds;
    while (!__atomic_load_n(&task->done, __ATOMIC_ACQUIRE)) {
        if (fs_seconds() >= end) return 0;
        struct timespec pause = {0, 2000000};
        nanosleep(&pause, NULL);
    }
    pthread_join(task->thread, NULL);
#endif
    free(task);
    return 1;
}

int fs_parallel_for(int n_items, int n_threads, FsWorkFn fn, void *context) {
    FsQueue queue = {fn, context, n_items, 0};
    if (n_threads < 1) n_threads = 1;
    if (n_threads > n_items) n_threads = n_items > 0 ? n_items : 1;
    FsWorker *workers = (FsWorker *)calloc((size_t)n_threads, sizeof(FsWorker));
    FsThread *threads = (FsThread *)calloc((size_t)n_threads, sizeof(FsThread));
    int started = 0, status = 0;
    if (!workers || !threads) {
        FsWorker self = {&queue, 0};
        fs_work(&self);
        free(workers);
        free(threads);
        return -1;
    }
    for (int t = 0; t < n_threads; ++t) workers[t] = (FsWorker){&queue, t};
    /* Thread 0 is the caller; the others are started here. */
    for (int t = 1; t < n_threads; ++t) {
#ifdef _WIN32
        threads[t] = CreateThread(NULL, 0, fs_thread_main, &workers[t], 0, NULL);
        if (!threads[t]) break;
#else
        if (pthread_create(&threads[t], NULL, fs_thread_main, &workers[t]) != 0) break;
#endif
        started = t;
    }
    fs_work(&workers[0]);
    for (int t = 1; t <= started; ++t) {
#ifdef _WIN32
        WaitForSingleObject(threads[t], INFINITE);
        CloseHandle(threads[t]);
#else
        pthread_join(threads[t], NULL);
#endif
    }
    if (started < n_threads - 1 && n_threads > 1) status = started == 0 ? -1 : 0;
    free(workers);
    free(threads);
    return status;
}
