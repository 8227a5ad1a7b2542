/* Instructions per fw_tick_1ms on the Cortex-M3 (make -C firmware bench): a session at 200 Hz with the
 * PRESSURE loop switching, fw_tx drained every tick and a HEARTBEAT received every 5 ms (the host's command of
 * each period). Built for BENCH_N = 100 and 200 ticks and run in QEMU one instruction per translation block
 * with -d exec: the difference of the two traces' lengths / 100 is the instructions of one tick, the set-up
 * cancelling out. The exit status is the core's state (1: still RUN, as it must be). */
#include <stdint.h>
#include "../core/fw_core.h"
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
static fw_t fw;
static uint8_t out[128];
int main(void) {
    uint8_t p[FW_LEN_START] = {FW_PROTOCOL_VERSION, 0, 0x34, 0x12, 200, 0, 100, 0,
                               0xa0, 0x86, 0x01, 0, 0xd0, 0xfb, 0x01, 0};
    uint8_t frame[FW_MAX_FRAME];
    fw_init(&fw, 0);
    fw_rx(&fw, frame, fw_encode(frame, FW_T_START, 0, 0, p, FW_LEN_START));
    uint8_t sp[6] = {0x60, 0xea, 0, 0, 0xe8, 0x03};
    fw_rx(&fw, frame, fw_encode(frame, FW_T_PRESSURE, 1, 0, sp, 6));
    size_t hb = fw_encode(frame, FW_T_HEARTBEAT, 2, 0, 0, 0);
    (void)fw_tx(&fw, out, sizeof out);
    fw_inputs_t in = {1500, 600, 0, 0};
    for (uint32_t i = 0; i < BENCH_N; i++) {
        in.pressure_adc = (uint16_t)(560u + (i * 7u) % 80u);
        fw_tick_1ms(&fw, &in);
        (void)fw_tx(&fw, out, sizeof out);
        if (i % 5u == 4u) fw_rx(&fw, frame, hb);
    }
    const uint32_t block[2] = {0x20026u, fw.state};
    (void)semihost(0x20u, block);
    for (;;) {
    }
}
