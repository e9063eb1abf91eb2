/* Memory read bandwidth of this machine: N threads sum one 150 MB float array ten times.
 * A decoded token of a pretrained backbone reads every weight once, so this bounds decoding:
 * tokens/s <= bandwidth / bytes of weights (BENCHMARKS.md, "The row decoder for SmolLM2").
 * gcc -O3 -march=native -o /tmp/bandwidth scripts/bandwidth.c -lpthread && /tmp/bandwidth 2 */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define N (150000000 / 4)
static float *a;
static int threads;
static float sums[64];

static void *run(void *p) {
    long id = (long)p, lo = id * (N / threads), hi = (id + 1) * (N / threads);
    float s[8] = {0};
    for (int r = 0; r < 10; r++)
        for (long i = lo; i + 8 <= hi; i += 8)
            for (int j = 0; j < 8; j++) s[j] += a[i + j];
    sums[id] = s[0] + s[1] + s[2] + s[3] + s[4] + s[5] + s[6] + s[7];
    return NULL;
}

int main(int argc, char **argv) {
    threads = argc > 1 ? atoi(argv[1]) : 1;
    if (threads < 1 || threads > 64) return 1;
    a = malloc(sizeof(float) * N);
    if (!a) return 1;
    for (long i = 0; i < N; i++) a[i] = 1;
    pthread_t th[64];
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long i = 0; i < threads; i++) pthread_create(&th[i], NULL, run, (void *)i);
    for (int i = 0; i < threads; i++) pthread_join(th[i], NULL);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double dt = (t1.tv_sec - t0.tv_sec) + (t1.tv_nsec - t0.tv_nsec) / 1e9;
    printf("%d threads: %.1f GB/s (checksum %.0f)\n", threads, 10 * 150e6 / dt / 1e9, sums[0]);
    return 0;
}
