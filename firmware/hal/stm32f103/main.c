/* mini F103 board support for the firmware core: 72 MHz from the 8 MHz crystal, USART1 at 921600 8N1 with an
 * interrupt-driven receive ring, ADC1 sampling the flex (PA0) and pressure (PA1) channels every millisecond,
 * the valve drivers on PB0/PB1, the 1 ms SysTick, TIM2 as a 1 MHz counter (tick cost), the IWDG at ~50 ms.
 *
 * Main loop: move received bytes into fw_rx; for each elapsed millisecond sample both channels, run
 * fw_tick_1ms, drive the valves, feed the IWDG; send fw_tx's bytes as USART1 has room. */
#include <stdint.h>

#include "../../core/fw_core.h"
#include "pinmap.h"
#include "regs.h"

#define RX_RING 256u  /* 2.7 ms of bytes at 921600 baud */
#define WAIT_LIMIT 100000u
#define ADC_WAIT_LIMIT 2000u

static fw_t fw;
static volatile uint8_t rx_ring[RX_RING];
static volatile uint16_t rx_head, rx_tail;
static volatile uint32_t rx_overruns;
static volatile uint32_t ms_pending;
static uint8_t tx_buf[64];
static uint16_t tx_n, tx_pos;
uint32_t tick_us_max;  /* longest fw_tick_1ms + ADC so far, in us (read it with a debugger) */

static void valves_out(uint8_t bits) {
    uint32_t set = 0, reset = 0;
    if (bits & FW_INFLATE) set |= 1u << PIN_INFLATE; else reset |= 1u << PIN_INFLATE;
#if EXHAUST_NORMALLY_OPEN
    if (bits & FW_EXHAUST) reset |= 1u << PIN_EXHAUST; else set |= 1u << PIN_EXHAUST;
#else
    if (bits & FW_EXHAUST) set |= 1u << PIN_EXHAUST; else reset |= 1u << PIN_EXHAUST;
#endif
    GPIO_BSRR(PIN_VALVE_PORT) = set | (reset << 16);
}

void hal_fault(void) {
    valves_out(FW_VENTED_VALVES);
    for (;;) {
        /* the IWDG is not fed: it resets the MCU, which comes up vented */
    }
}

void HardFault_Handler(void) { hal_fault(); }

void SysTick_Handler(void) { ms_pending++; }

void USART1_IRQHandler(void) {
    uint32_t sr = USART_SR(USART1_BASE);
    if (sr & (BIT(USART1_SR_RXNE) | BIT(USART1_SR_ORE))) {
        uint8_t b = (uint8_t)USART_DR(USART1_BASE);  /* reading DR after SR also clears ORE */
        if (sr & BIT(USART1_SR_ORE)) rx_overruns++;
        uint16_t next = (uint16_t)((rx_head + 1u) % RX_RING);
        if (next != rx_tail) {
            rx_ring[rx_head] = b;
            rx_head = next;
        } else {
            rx_overruns++;
        }
    }
}

static void wait_bit(volatile uint32_t *reg, uint32_t mask) {
    for (uint32_t i = 0; i < WAIT_LIMIT && !(*reg & mask); i++) {
    }
}

static void clock_72mhz(void) {
    RCC_CR |= BIT(RCC_CR_HSEON);
    wait_bit(&RCC_CR, BIT(RCC_CR_HSERDY));
    FLASH_ACR = (2u << FLASH_ACR_LATENCY_Pos) | BIT(FLASH_ACR_PRFTBE);     /* 2 wait states above 48 MHz */
    RCC_CFGR = (4u << RCC_CFGR_PPRE1_Pos)                                   /* APB1 = 36 MHz */
               | (2u << RCC_CFGR_ADCPRE_Pos)                                /* ADC = 72/6 = 12 MHz */
               | BIT(RCC_CFGR_PLLSRC) | (7u << RCC_CFGR_PLLMUL_Pos);         /* PLL = 8 MHz x 9 */
    RCC_CR |= BIT(RCC_CR_PLLON);
    wait_bit(&RCC_CR, BIT(RCC_CR_PLLRDY));
    RCC_CFGR |= 2u << RCC_CFGR_SW_Pos;                                       /* SYSCLK = PLL */
    for (uint32_t i = 0; i < WAIT_LIMIT && ((RCC_CFGR >> RCC_CFGR_SWS_Pos) & 3u) != 2u; i++) {
    }
}

static void gpio_mode(uint32_t port, uint32_t pin, uint32_t mode) {
    volatile uint32_t *cr = pin < 8u ? &GPIO_CRL(port) : &GPIO_CRH(port);
    uint32_t shift = (pin % 8u) * 4u;
    *cr = (*cr & ~(0xFu << shift)) | (mode << shift);
}

static void gpio_init(void) {
    RCC_APB2ENR |= BIT(RCC_APB2ENR_IOPAEN) | BIT(RCC_APB2ENR_IOPBEN) | BIT(RCC_APB2ENR_IOPCEN)
                   | BIT(RCC_APB2ENR_AFIOEN) | BIT(RCC_APB2ENR_ADC1EN) | BIT(RCC_APB2ENR_USART1EN);
    valves_out(FW_VENTED_VALVES);  /* the output latch first, then the pins become outputs */
    gpio_mode(PIN_VALVE_PORT, PIN_INFLATE, GPIO_MODE_OUT_PP_2MHZ);
    gpio_mode(PIN_VALVE_PORT, PIN_EXHAUST, GPIO_MODE_OUT_PP_2MHZ);
    GPIO_BSRR(PIN_LED_PORT) = 1u << PIN_LED;  /* LED off */
    gpio_mode(PIN_LED_PORT, PIN_LED, GPIO_MODE_OUT_PP_2MHZ);
    gpio_mode(PIN_FLEX_PORT, PIN_FLEX, GPIO_MODE_ANALOG);
    gpio_mode(PIN_PRESSURE_PORT, PIN_PRESSURE, GPIO_MODE_ANALOG);
    gpio_mode(PIN_TX_PORT, PIN_TX, GPIO_MODE_AF_PP_50MHZ);
    gpio_mode(PIN_RX_PORT, PIN_RX, GPIO_MODE_IN_FLOATING);
}

static void usart1_init(void) {
    /* 72 MHz / (16 x 921600) = 4.8828 -> mantissa 4, fraction 14 (4.875): 923.1 kBd, +0.16 % */
    uint32_t div16 = (PCLK2_HZ + BAUD / 2u) / BAUD;  /* the divider in 1/16ths */
    USART_BRR(USART1_BASE) = div16;
    USART_CR1(USART1_BASE) = BIT(USART1_CR1_UE) | BIT(USART1_CR1_TE) | BIT(USART1_CR1_RE) | BIT(USART1_CR1_RXNEIE);
    NVIC_ISER(USART1_IRQn / 32u) = 1u << (USART1_IRQn % 32u);
}

static void adc_init(void) {
    ADC1_SMPR2 = (5u << ADC1_SMPR2_SMP0_Pos) | (5u << ADC1_SMPR2_SMP1_Pos);  /* 55.5 cycles: 5.7 us a channel */
    ADC1_SQR1 = 0u;                                                          /* one conversion per start */
    ADC1_CR2 = BIT(ADC1_CR2_ADON) | (7u << ADC1_CR2_EXTSEL_Pos) | BIT(ADC1_CR2_EXTTRIG);  /* SWSTART trigger */
    for (volatile uint32_t i = 0; i < 1000u; i++) {
    }
    ADC1_CR2 |= BIT(ADC1_CR2_RSTCAL);
    for (uint32_t i = 0; i < WAIT_LIMIT && (ADC1_CR2 & BIT(ADC1_CR2_RSTCAL)); i++) {
    }
    ADC1_CR2 |= BIT(ADC1_CR2_CAL);
    for (uint32_t i = 0; i < WAIT_LIMIT && (ADC1_CR2 & BIT(ADC1_CR2_CAL)); i++) {
    }
}

/* one conversion of channel ch; 0xFFFF on a timeout */
static uint16_t adc_read(uint32_t ch) {
    ADC1_SQR3 = ch << ADC1_SQR3_SQ1_Pos;
    ADC1_CR2 |= BIT(ADC1_CR2_SWSTART);
    for (uint32_t i = 0; i < ADC_WAIT_LIMIT; i++) {
        if (ADC1_SR & BIT(ADC1_SR_EOC)) {
            return (uint16_t)(ADC1_DR & 0x0FFFu);  /* reading DR clears EOC */
        }
    }
    return 0xFFFFu;
}

static void timer_init(void) {
    RCC_APB1ENR |= BIT(RCC_APB1ENR_TIM2EN);
    TIM2_PSC = 72u - 1u;  /* TIM2 clock 72 MHz (APB1 x2) -> 1 MHz */
    TIM2_ARR = 0xFFFFu;
    TIM2_EGR = BIT(TIM2_EGR_UG);
    TIM2_CR1 = BIT(TIM2_CR1_CEN);
}

static void iwdg_init(void) {
    IWDG_KR = IWDG_KEY_ACCESS;
    IWDG_PR = 0u;    /* LSI / 4: 10 kHz */
    IWDG_RLR = 500u; /* 50 ms */
    IWDG_KR = IWDG_KEY_RELOAD;
    IWDG_KR = IWDG_KEY_ENABLE;
}

static void systick_init(void) {
    REG32(SYST_RVR) = SYSCLK_HZ / 1000u - 1u;
    REG32(SYST_CVR) = 0u;
    REG32(SYST_CSR) = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE;
}

int main(void) {
    clock_72mhz();
    gpio_init();
    fw_init(&fw, 0);
    usart1_init();
    adc_init();
    timer_init();
    iwdg_init();
    systick_init();
    for (;;) {
        while (rx_tail != rx_head) {
            uint8_t b = rx_ring[rx_tail];
            rx_tail = (uint16_t)((rx_tail + 1u) % RX_RING);
            fw_rx(&fw, &b, 1u);
            valves_out(fw_valves(&fw));  /* a VALVES or VENT frame acts at once */
        }
        if (ms_pending) {
            __asm volatile("cpsid i");
            ms_pending--;
            __asm volatile("cpsie i");
            uint16_t t0 = (uint16_t)TIM2_CNT;
            fw_inputs_t in = {0};
            uint16_t f = adc_read(ADC_CH_FLEX);
            uint16_t p = adc_read(ADC_CH_PRESSURE);
            in.adc_fault = (uint8_t)(f == 0xFFFFu || p == 0xFFFFu || rx_overruns != 0u);
            in.flex_adc = f == 0xFFFFu ? 0u : f;
            in.pressure_adc = p == 0xFFFFu ? 4095u : p;  /* a failed conversion reads full scale: p_abort trips */
            rx_overruns = 0u;
            valves_out(fw_tick_1ms(&fw, &in));
            uint16_t dt = (uint16_t)((uint16_t)TIM2_CNT - t0);
            if (dt > tick_us_max) tick_us_max = dt;
            if (fw.state == FW_IDLE) GPIO_BSRR(PIN_LED_PORT) = 1u << PIN_LED;
            else GPIO_BRR(PIN_LED_PORT) = 1u << PIN_LED;
            IWDG_KR = IWDG_KEY_RELOAD;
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
