/* STM32F103 registers used by the mini F103 HAL, written by hand from the reference manual (RM0008).
 *
 * Naming, which tests/firmware/test_hal_svd.py parses and checks against the STM32F103xx.svd of the pyocd wheel:
 *   <PERIPH>_BASE               peripheral base address
 *   <PERIPH>_<REG>_OFFSET       register offset from the base
 *   <PERIPH>_<REG>_<FIELD>_Pos  bit position of a field, <..>_Len its width in bits
 *   <NAME>_IRQn                 NVIC interrupt number
 * GPIOx and USARTx share one register layout (checked on GPIOA and USART1; the bases of all are checked).
 * SysTick (SYST_*) is part of the Cortex-M3 core, not in the vendor SVD: its addresses are the ARMv7-M
 * architecture's (checked against those constants). */
#ifndef SOFTSMC_STM32F103_REGS_H
#define SOFTSMC_STM32F103_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

/* ---------------------------------------------------------------- RCC */
#define RCC_BASE 0x40021000u
#define RCC_CR_OFFSET 0x00u
#define RCC_CR_HSEON_Pos 16u
#define RCC_CR_HSEON_Len 1u
#define RCC_CR_HSERDY_Pos 17u
#define RCC_CR_HSERDY_Len 1u
#define RCC_CR_PLLON_Pos 24u
#define RCC_CR_PLLON_Len 1u
#define RCC_CR_PLLRDY_Pos 25u
#define RCC_CR_PLLRDY_Len 1u
#define RCC_CFGR_OFFSET 0x04u
#define RCC_CFGR_SW_Pos 0u
#define RCC_CFGR_SW_Len 2u
#define RCC_CFGR_SWS_Pos 2u
#define RCC_CFGR_SWS_Len 2u
#define RCC_CFGR_HPRE_Pos 4u
#define RCC_CFGR_HPRE_Len 4u
#define RCC_CFGR_PPRE1_Pos 8u
#define RCC_CFGR_PPRE1_Len 3u
#define RCC_CFGR_PPRE2_Pos 11u
#define RCC_CFGR_PPRE2_Len 3u
#define RCC_CFGR_ADCPRE_Pos 14u
#define RCC_CFGR_ADCPRE_Len 2u
#define RCC_CFGR_PLLSRC_Pos 16u
#define RCC_CFGR_PLLSRC_Len 1u
#define RCC_CFGR_PLLXTPRE_Pos 17u
#define RCC_CFGR_PLLXTPRE_Len 1u
#define RCC_CFGR_PLLMUL_Pos 18u
#define RCC_CFGR_PLLMUL_Len 4u
#define RCC_APB2ENR_OFFSET 0x18u
#define RCC_APB2ENR_AFIOEN_Pos 0u
#define RCC_APB2ENR_AFIOEN_Len 1u
#define RCC_APB2ENR_IOPAEN_Pos 2u
#define RCC_APB2ENR_IOPAEN_Len 1u
#define RCC_APB2ENR_IOPBEN_Pos 3u
#define RCC_APB2ENR_IOPBEN_Len 1u
#define RCC_APB2ENR_IOPCEN_Pos 4u
#define RCC_APB2ENR_IOPCEN_Len 1u
#define RCC_APB2ENR_ADC1EN_Pos 9u
#define RCC_APB2ENR_ADC1EN_Len 1u
#define RCC_APB2ENR_USART1EN_Pos 14u
#define RCC_APB2ENR_USART1EN_Len 1u
#define RCC_APB1ENR_OFFSET 0x1Cu
#define RCC_APB1ENR_TIM2EN_Pos 0u
#define RCC_APB1ENR_TIM2EN_Len 1u
#define RCC_APB1ENR_USART2EN_Pos 17u
#define RCC_APB1ENR_USART2EN_Len 1u
#define RCC_CSR_OFFSET 0x24u
#define RCC_CSR_LSION_Pos 0u
#define RCC_CSR_LSION_Len 1u
#define RCC_CSR_LSIRDY_Pos 1u
#define RCC_CSR_LSIRDY_Len 1u

/* ---------------------------------------------------------------- FLASH (wait states for 72 MHz) */
#define FLASH_BASE 0x40022000u
#define FLASH_ACR_OFFSET 0x00u
#define FLASH_ACR_LATENCY_Pos 0u
#define FLASH_ACR_LATENCY_Len 3u
#define FLASH_ACR_PRFTBE_Pos 4u
#define FLASH_ACR_PRFTBE_Len 1u

/* ---------------------------------------------------------------- GPIO */
#define GPIOA_BASE 0x40010800u
#define GPIOB_BASE 0x40010C00u
#define GPIOC_BASE 0x40011000u
#define GPIOA_CRL_OFFSET 0x00u
#define GPIOA_CRH_OFFSET 0x04u
#define GPIOA_IDR_OFFSET 0x08u
#define GPIOA_ODR_OFFSET 0x0Cu
#define GPIOA_BSRR_OFFSET 0x10u
#define GPIOA_BRR_OFFSET 0x14u
/* CNF/MODE nibbles of CRL/CRH */
#define GPIO_MODE_ANALOG 0x0u        /* CNF 00, MODE 00: analog input */
#define GPIO_MODE_OUT_PP_2MHZ 0x2u   /* CNF 00, MODE 10: push-pull output, 2 MHz */
#define GPIO_MODE_AF_PP_50MHZ 0xBu   /* CNF 10, MODE 11: alternate-function push-pull, 50 MHz */
#define GPIO_MODE_IN_FLOATING 0x4u   /* CNF 01, MODE 00: floating input */

/* ---------------------------------------------------------------- USART (USART1: the protocol) */
#define USART1_BASE 0x40013800u
#define USART2_BASE 0x40004400u
#define USART1_SR_OFFSET 0x00u
#define USART1_SR_ORE_Pos 3u
#define USART1_SR_ORE_Len 1u
#define USART1_SR_RXNE_Pos 5u
#define USART1_SR_RXNE_Len 1u
#define USART1_SR_TC_Pos 6u
#define USART1_SR_TC_Len 1u
#define USART1_SR_TXE_Pos 7u
#define USART1_SR_TXE_Len 1u
#define USART1_DR_OFFSET 0x04u
#define USART1_DR_DR_Pos 0u
#define USART1_DR_DR_Len 9u
#define USART1_BRR_OFFSET 0x08u
#define USART1_BRR_DIV_Fraction_Pos 0u
#define USART1_BRR_DIV_Fraction_Len 4u
#define USART1_BRR_DIV_Mantissa_Pos 4u
#define USART1_BRR_DIV_Mantissa_Len 12u
#define USART1_CR1_OFFSET 0x0Cu
#define USART1_CR1_RE_Pos 2u
#define USART1_CR1_RE_Len 1u
#define USART1_CR1_TE_Pos 3u
#define USART1_CR1_TE_Len 1u
#define USART1_CR1_RXNEIE_Pos 5u
#define USART1_CR1_RXNEIE_Len 1u
#define USART1_CR1_UE_Pos 13u
#define USART1_CR1_UE_Len 1u

/* ---------------------------------------------------------------- ADC1 */
#define ADC1_BASE 0x40012400u
#define ADC1_SR_OFFSET 0x00u
#define ADC1_SR_EOC_Pos 1u
#define ADC1_SR_EOC_Len 1u
#define ADC1_CR2_OFFSET 0x08u
#define ADC1_CR2_ADON_Pos 0u
#define ADC1_CR2_ADON_Len 1u
#define ADC1_CR2_CAL_Pos 2u
#define ADC1_CR2_CAL_Len 1u
#define ADC1_CR2_RSTCAL_Pos 3u
#define ADC1_CR2_RSTCAL_Len 1u
#define ADC1_CR2_EXTSEL_Pos 17u
#define ADC1_CR2_EXTSEL_Len 3u
#define ADC1_CR2_EXTTRIG_Pos 20u
#define ADC1_CR2_EXTTRIG_Len 1u
#define ADC1_CR2_SWSTART_Pos 22u
#define ADC1_CR2_SWSTART_Len 1u
#define ADC1_SMPR2_OFFSET 0x10u
#define ADC1_SMPR2_SMP0_Pos 0u
#define ADC1_SMPR2_SMP0_Len 3u
#define ADC1_SMPR2_SMP1_Pos 3u
#define ADC1_SMPR2_SMP1_Len 3u
#define ADC1_SQR1_OFFSET 0x2Cu
#define ADC1_SQR1_L_Pos 20u
#define ADC1_SQR1_L_Len 4u
#define ADC1_SQR3_OFFSET 0x34u
#define ADC1_SQR3_SQ1_Pos 0u
#define ADC1_SQR3_SQ1_Len 5u
#define ADC1_DR_OFFSET 0x4Cu
#define ADC1_DR_DATA_Pos 0u
#define ADC1_DR_DATA_Len 16u

/* ---------------------------------------------------------------- TIM2 (free-running 1 MHz counter: cycle and
 * tick-duration measurement) */
#define TIM2_BASE 0x40000000u
#define TIM2_CR1_OFFSET 0x00u
#define TIM2_CR1_CEN_Pos 0u
#define TIM2_CR1_CEN_Len 1u
#define TIM2_EGR_OFFSET 0x14u
#define TIM2_EGR_UG_Pos 0u
#define TIM2_EGR_UG_Len 1u
#define TIM2_CNT_OFFSET 0x24u
#define TIM2_CNT_CNT_Pos 0u
#define TIM2_CNT_CNT_Len 16u
#define TIM2_PSC_OFFSET 0x28u
#define TIM2_PSC_PSC_Pos 0u
#define TIM2_PSC_PSC_Len 16u
#define TIM2_ARR_OFFSET 0x2Cu
#define TIM2_ARR_ARR_Pos 0u
#define TIM2_ARR_ARR_Len 16u

/* ---------------------------------------------------------------- IWDG (the hardware watchdog, LSI ~40 kHz) */
#define IWDG_BASE 0x40003000u
#define IWDG_KR_OFFSET 0x00u
#define IWDG_KR_KEY_Pos 0u
#define IWDG_KR_KEY_Len 16u
#define IWDG_PR_OFFSET 0x04u
#define IWDG_PR_PR_Pos 0u
#define IWDG_PR_PR_Len 3u
#define IWDG_RLR_OFFSET 0x08u
#define IWDG_RLR_RL_Pos 0u
#define IWDG_RLR_RL_Len 12u
#define IWDG_SR_OFFSET 0x0Cu
#define IWDG_SR_PVU_Pos 0u
#define IWDG_SR_PVU_Len 1u
#define IWDG_SR_RVU_Pos 1u
#define IWDG_SR_RVU_Len 1u
#define IWDG_KEY_RELOAD 0xAAAAu
#define IWDG_KEY_ENABLE 0xCCCCu
#define IWDG_KEY_ACCESS 0x5555u

/* ---------------------------------------------------------------- NVIC and interrupt numbers */
#define NVIC_BASE 0xE000E000u
#define NVIC_ISER0_OFFSET 0x100u
#define NVIC_ISER1_OFFSET 0x104u
#define TIM2_IRQn 28u
#define USART1_IRQn 37u
#define USART2_IRQn 38u

/* ---------------------------------------------------------------- SysTick (ARMv7-M core) */
#define SYST_CSR 0xE000E010u
#define SYST_RVR 0xE000E014u
#define SYST_CVR 0xE000E018u
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2)

/* register accessors */
#define RCC_CR REG32(RCC_BASE + RCC_CR_OFFSET)
#define RCC_CFGR REG32(RCC_BASE + RCC_CFGR_OFFSET)
#define RCC_APB2ENR REG32(RCC_BASE + RCC_APB2ENR_OFFSET)
#define RCC_APB1ENR REG32(RCC_BASE + RCC_APB1ENR_OFFSET)
#define RCC_CSR REG32(RCC_BASE + RCC_CSR_OFFSET)
#define FLASH_ACR REG32(FLASH_BASE + FLASH_ACR_OFFSET)
#define GPIO_CRL(base) REG32((base) + GPIOA_CRL_OFFSET)
#define GPIO_CRH(base) REG32((base) + GPIOA_CRH_OFFSET)
#define GPIO_BSRR(base) REG32((base) + GPIOA_BSRR_OFFSET)
#define GPIO_BRR(base) REG32((base) + GPIOA_BRR_OFFSET)
#define USART_SR(base) REG32((base) + USART1_SR_OFFSET)
#define USART_DR(base) REG32((base) + USART1_DR_OFFSET)
#define USART_BRR(base) REG32((base) + USART1_BRR_OFFSET)
#define USART_CR1(base) REG32((base) + USART1_CR1_OFFSET)
#define ADC1_SR REG32(ADC1_BASE + ADC1_SR_OFFSET)
#define ADC1_CR2 REG32(ADC1_BASE + ADC1_CR2_OFFSET)
#define ADC1_SMPR2 REG32(ADC1_BASE + ADC1_SMPR2_OFFSET)
#define ADC1_SQR1 REG32(ADC1_BASE + ADC1_SQR1_OFFSET)
#define ADC1_SQR3 REG32(ADC1_BASE + ADC1_SQR3_OFFSET)
#define ADC1_DR REG32(ADC1_BASE + ADC1_DR_OFFSET)
#define TIM2_CR1 REG32(TIM2_BASE + TIM2_CR1_OFFSET)
#define TIM2_EGR REG32(TIM2_BASE + TIM2_EGR_OFFSET)
#define TIM2_CNT REG32(TIM2_BASE + TIM2_CNT_OFFSET)
#define TIM2_PSC REG32(TIM2_BASE + TIM2_PSC_OFFSET)
#define TIM2_ARR REG32(TIM2_BASE + TIM2_ARR_OFFSET)
#define IWDG_KR REG32(IWDG_BASE + IWDG_KR_OFFSET)
#define IWDG_PR REG32(IWDG_BASE + IWDG_PR_OFFSET)
#define IWDG_RLR REG32(IWDG_BASE + IWDG_RLR_OFFSET)
#define IWDG_SR REG32(IWDG_BASE + IWDG_SR_OFFSET)
#define NVIC_ISER(n) REG32(NVIC_BASE + NVIC_ISER0_OFFSET + 4u * (n))

#define BIT(name) (1u << name##_Pos)

#endif
