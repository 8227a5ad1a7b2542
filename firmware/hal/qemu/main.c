/* QEMU stm32vldiscovery board support (docs/firmware.md, "QEMU"): QEMU models the CPU, NVIC, SysTick and the
 * USARTs of that machine, not its RCC, GPIO, ADC, timers or IWDG. So:
 *   USART1  the protocol, exactly as on the mini F103;
 *   USART2  a side channel standing in for the ADC and the valve pins:
 *           in:  0xC3, flex >> 6, flex & 0x3F, pressure >> 6, pressure & 0x3F, bits (bit0 adc_fault, bit1 estop)
 *                (every byte after the marker is < 0x40, so a receiver resynchronises on the marker);
 *           out: 0x80 | valve bits, on every change of the driven bits and every 100 ms.
 * SysTick at the 24 MHz core clock gives the 1 ms tick (QEMU drops ticks under load: never time anything). */
#include <stdint.h>

#include "../../core/fw_core.h"
#include "../stm32f103/regs.h"

#define CORE_HZ 24000000u

static fw_t fw;
static volatile uint32_t ms_pending;
static fw_inputs_t inputs;
static uint8_t side[6];
static uint8_t side_n;
static uint8_t tx_buf[64];
static uint16_t tx_n, tx_pos;

void hal_fault(void) {
    for (;;) {
    }
}

void SysTick_Handler(void) { ms_pending++; }

static void usart_init(uint32_t base) {
    USART_BRR(base) = 0x0Du;  /* ignored by QEMU */
    USART_CR1(base) = BIT(USART1_CR1_UE) | BIT(USART1_CR1_TE) | BIT(USART1_CR1_RE);
}

static void usart_put(uint32_t base, uint8_t b) {
    for (uint32_t i = 0; i < 100000u && !(USART_SR(base) & BIT(USART1_SR_TXE)); i++) {
    }
    USART_DR(base) = b;
}

static void side_byte(uint8_t b) {
    if (b == 0xC3u) {  /* the marker starts a packet */
        side_n = 1;
        return;
    }
    if (side_n == 0u) {
        return;  /* not synchronised yet */
    }
    side[side_n++] = b;
    if (side_n == 6u) {
        inputs.flex_adc = (uint16_t)(((uint16_t)side[1] << 6) | side[2]);
        inputs.pressure_adc = (uint16_t)(((uint16_t)side[3] << 6) | side[4]);
        inputs.adc_fault = (uint8_t)(side[5] & 1u);
        inputs.estop = (uint8_t)((side[5] >> 1) & 1u);
        side_n = 0;
    }
}

int main(void) {
    fw_init(&fw, 0);
    usart_init(USART1_BASE);
    usart_init(USART2_BASE);
    REG32(SYST_RVR) = CORE_HZ / 1000u - 1u;
    REG32(SYST_CVR) = 0u;
    REG32(SYST_CSR) = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE;
    uint8_t reported = 0xFFu;
    uint32_t since_report = 0;
    for (;;) {
        while (USART_SR(USART1_BASE) & BIT(USART1_SR_RXNE)) {
            uint8_t b = (uint8_t)USART_DR(USART1_BASE);
            fw_rx(&fw, &b, 1u);
        }
        while (USART_SR(USART2_BASE) & BIT(USART1_SR_RXNE)) {
            side_byte((uint8_t)USART_DR(USART2_BASE));
        }
        if (ms_pending) {
            __asm volatile("cpsid i");
            ms_pending--;
            __asm volatile("cpsie i");
            fw_tick_1ms(&fw, &inputs);
            inputs.estop = 0;
            since_report++;
        }
        uint8_t v = fw_valves(&fw);
        if (v != reported || since_report >= 100u) {
            usart_put(USART2_BASE, (uint8_t)(0x80u | v));
            reported = v;
            since_report = 0;
        }
        if (tx_pos == tx_n) {
            tx_n = (uint16_t)fw_tx(&fw, tx_buf, sizeof tx_buf);
            tx_pos = 0;
        }
        while (tx_pos < tx_n && (USART_SR(USART1_BASE) & BIT(USART1_SR_TXE))) {
            USART_DR(USART1_BASE) = tx_buf[tx_pos++];
        }
    }
}
