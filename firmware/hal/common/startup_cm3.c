/* Cortex-M3 start-up: vector table, .data copy, .bss clear, then main(). Handlers a HAL does not define are
 * the default handler, which calls hal_fault() (vent and wait for the hardware watchdog). */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void hal_fault(void);

void Reset_Handler(void);
void Default_Handler(void);
void NMI_Handler(void) __attribute__((weak, alias("Default_Handler")));
void HardFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));
void USART1_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));
void USART2_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));

#define N_IRQ 60u
typedef void (*vector_t)(void);

__attribute__((section(".isr_vector"), used)) const vector_t vectors[16u + N_IRQ] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = NMI_Handler,
    [3] = HardFault_Handler,
    [4] = Default_Handler, [5] = Default_Handler, [6] = Default_Handler,
    [11] = Default_Handler, [12] = Default_Handler, [14] = Default_Handler,
    [15] = SysTick_Handler,
    [16u + 37u] = USART1_IRQHandler,
    [16u + 38u] = USART2_IRQHandler,
};

void Reset_Handler(void) {
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    (void)main();
    hal_fault();
}

void Default_Handler(void) { hal_fault(); }
