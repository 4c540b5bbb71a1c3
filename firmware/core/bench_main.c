/*
 * bench_main.c -- the core's cost per sample and per received frame in a C loop, on this machine
 * (heli_hil/bench/firmware.py builds it with firmware_sim.c_build.build_bench and reads its one
 * JSON line).  Not part of the firmware: a host program, so it may use the host's clock.
 *
 *   heli_fw_bench [N]   N samples and N MotorCommands (default 1000000)
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "heli_fw.h"

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static void put16(uint8_t *p, unsigned v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
}

int main(int argc, char **argv)
{
    static heli_fw fw;   /* the bench's one instance (the core itself has no globals) */
    heli_fw_config cfg = {50000u, 20000u, 100000u, 24000, {-2000, -500}, {2000, 500}, {35, 35, 70}, 5000, 20000u,
                          20u};
    heli_fw_inputs in = {{0, 0, 0}, 1u, {0, 0}, 0u};
    heli_fw_frame f;
    uint8_t arm[4] = {HELI_CMD_ARM, HELI_ENABLE_KEY, 0u, 0u}, cmd[8];
    long n = argc > 1 ? atol(argv[1]) : 1000000L, i;
    unsigned long frames = 0u;
    double t0, t_sample, t_frame;
    if (n <= 0 || heli_fw_init(&fw, &cfg) != 0) return 2;
    t0 = now_ns();
    for (i = 0; i < n; i++) {   /* a sample a ms: Encoders each, RigStatus every 20, RigHeartbeat every 100 */
        uint32_t t = (uint32_t)i * 1000u;
        in.counts[0] = (int32_t)(i & 15);
        in.publish_us = t;
        heli_fw_on_sample(&fw, t, &in);
        while (heli_fw_pop_frame(&fw, &f)) frames++;
    }
    t_sample = (now_ns() - t0) / (double)n;
    (void)heli_fw_on_frame(&fw, HELI_ID_ENABLE, arm, 4u, (uint32_t)n * 1000u);
    while (heli_fw_pop_frame(&fw, &f)) frames++;
    t0 = now_ns();
    for (i = 0; i < n; i++) {   /* MotorCommands of the armed sequence, each applied */
        put16(&cmd[0], (unsigned)(5000 + (i & 1023)));
        put16(&cmd[2], 4000u);
        put16(&cmd[4], (unsigned)(i + 1) & 0xFFFFu);
        put16(&cmd[6], (unsigned)(n - 1) & 0xFFFFu);
        (void)heli_fw_on_frame(&fw, HELI_ID_MOTOR_COMMAND, cmd, 8u, (uint32_t)n * 1000u);
        while (heli_fw_pop_frame(&fw, &f)) frames++;
    }
    t_frame = (now_ns() - t0) / (double)n;
    printf("{\"n\": %ld, \"sample_ns\": %.1f, \"frame_ns\": %.1f, \"applied\": %lu, \"frames_out\": %lu}\n", n,
           t_sample, t_frame, (unsigned long)heli_fw_counters_get(&fw)->applied, frames);
    return heli_fw_counters_get(&fw)->applied == (uint32_t)n ? 0 : 1;
}
