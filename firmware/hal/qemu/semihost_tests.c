/* The core's unit tests on the Cortex-M3 under qemu-system-arm with semihosting: output through SYS_WRITE0,
 * exit status = failed checks through SYS_EXIT_EXTENDED (ADP_Stopped_ApplicationExit, subcode). */
#include <stdint.h>

#include "../../tests/test_core.h"

static uint32_t semihost(uint32_t op, const void *arg) {
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void test_write(const char *s) { (void)semihost(0x04u, s); }

void hal_fault(void) {
    test_write("FAULT\n");
    const uint32_t block[2] = {0x20026u, 255u};
    (void)semihost(0x20u, block);
    for (;;) {
    }
}

void HardFault_Handler(void) { hal_fault(); }

int main(void) {
    const uint32_t block[2] = {0x20026u, (uint32_t)fw_run_tests()};
    (void)semihost(0x20u, block);
    for (;;) {
    }
}
