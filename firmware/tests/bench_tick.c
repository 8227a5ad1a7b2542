/* The core's work per 1 ms tick on the Cortex-M3 (make firmware-bench; docs/firmware.md, "Cost of a tick").
 *
 * Each millisecond is what the board's main loop (hal/stm32f103/main.c) does with the core in it: the bytes
 * the host sent in that millisecond go into fw_rx one at a time (with fw_valves after each, as the board drives
 * the pins at once), then fw_tick_1ms, then fw_tx drains the output in 64-byte pieces. bench_mark() runs at the
 * start of every millisecond: tools/m3cycles.py splits QEMU's instruction trace (-singlestep -d exec) there and
 * prices each millisecond's instructions in Cortex-M3 cycles.
 *
 * BENCH_SCENARIO 0, "paper": 200 Hz SENSOR, the PRESSURE loop switching, a HEARTBEAT every 5 ms (the host's
 *   command of each period), BENCH_N ms.
 * BENCH_SCENARIO 1, "worst": 1000 Hz SENSOR (a frame every tick, the protocol's most) and a PRESSURE command
 *   every millisecond (the host answering each frame), the START (decode, START_ACK, LIMITS) in the first
 *   millisecond and the STOP (VENTED event, STATUS) in the last.
 * The exit status (semihosting) is 0 when the core was in RUN for the whole stream and ended as the scenario
 * says (IDLE after the STOP; RUN in "paper"), else 1. */
#include <stdint.h>

#include "../core/fw_core.h"

#ifndef BENCH_N
#define BENCH_N 100u
#endif
#ifndef BENCH_SCENARIO
#define BENCH_SCENARIO 0
#endif

static uint32_t semihost(uint32_t op, const void *arg) {
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void hal_fault(void) {
    for (;;) {
    }
}

/* the trace is split where this runs: one call at the start of each millisecond */
__attribute__((noinline)) void bench_mark(void) { __asm__ volatile("" ::: "memory"); }

static fw_t fw;
static uint8_t tx_buf[64];
static volatile uint8_t pins;

static void feed(const uint8_t *bytes, size_t n) {
    for (size_t i = 0; i < n; i++) {
        fw_rx(&fw, bytes + i, 1u);
        pins = fw_valves(&fw);
    }
}

static void drain(void) {
    while (fw_tx(&fw, tx_buf, sizeof tx_buf) == sizeof tx_buf) {
    }
}

int main(void) {
    uint8_t start[FW_LEN_START] = {FW_PROTOCOL_VERSION, 0, 0x34, 0x12, BENCH_SCENARIO ? 0xe8 : 200,
                                   BENCH_SCENARIO ? 0x03 : 0, 100, 0, 0xa0, 0x86, 0x01, 0, 0xd0, 0xfb, 0x01, 0};
    uint8_t sp[FW_LEN_PRESSURE] = {0x60, 0xea, 0, 0, 0xe8, 0x03};
    uint8_t f_start[FW_MAX_FRAME];
    size_t n_start = fw_encode(f_start, FW_T_START, 0, 0, start, FW_LEN_START);
    fw_init(&fw, 0);
    drain();
    fw_inputs_t in = {1500, 600, 0, 0};
    uint32_t run = 1;
#if BENCH_SCENARIO == 0
    uint8_t f_cmd[FW_MAX_FRAME];
    feed(f_start, n_start);
    size_t n = fw_encode(f_cmd, FW_T_PRESSURE, 1, 0, sp, FW_LEN_PRESSURE);
    feed(f_cmd, n);
    drain();
    n = fw_encode(f_cmd, FW_T_HEARTBEAT, 2, 0, 0, 0);
    for (uint32_t i = 0; i < BENCH_N; i++) {
        bench_mark();
        if (i % 5u == 4u) feed(f_cmd, n);
        in.pressure_adc = (uint16_t)(560u + (i * 7u) % 80u);
        pins = fw_tick_1ms(&fw, &in);
        drain();
        run &= fw.state == FW_RUN;
    }
    bench_mark();
    uint32_t ok = run;
#else
    /* the host's frames, encoded beforehand (the host's work): a PRESSURE answering each SENSOR, fresh SEQ */
    static uint8_t cmds[BENCH_N][FW_HEADER_SIZE + FW_LEN_PRESSURE + FW_CRC_SIZE];
    uint8_t f_stop[FW_MAX_FRAME];
    size_t n_stop = fw_encode(f_stop, FW_T_STOP, 0xFFFFu, 0, 0, 0);
    for (uint32_t i = 1; i < BENCH_N; i++) {
        (void)fw_encode(cmds[i], FW_T_PRESSURE, (uint16_t)i, 0, sp, FW_LEN_PRESSURE);
    }
    for (uint32_t i = 0; i < BENCH_N; i++) {
        bench_mark();
        if (i == 0u) feed(f_start, n_start);
        else feed(cmds[i], sizeof cmds[i]);
        if (i == BENCH_N - 1u) feed(f_stop, n_stop);
        else run &= fw.state == FW_RUN;
        in.pressure_adc = (uint16_t)(560u + (i * 7u) % 80u);
        pins = fw_tick_1ms(&fw, &in);
        drain();
    }
    bench_mark();
    uint32_t ok = run && fw.state == FW_IDLE;
#endif
    const uint32_t block[2] = {0x20026u, ok ? 0u : 1u};
    (void)semihost(0x20u, block);
    for (;;) {
    }
}
