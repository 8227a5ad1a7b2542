/* The mini F103 board's pin map (STM32F103C8T6, 8 MHz crystal), docs/firmware.md "Pin map and wiring".
 *
 *   PA9   USART1_TX  -> host RX (USB-serial adapter, 3.3 V TTL), 921600 8N1
 *   PA10  USART1_RX  <- host TX
 *   PA0   ADC12_IN0  flex sensor divider (flex sensor to ground, fixed resistor to 3.3 V)
 *   PA1   ADC12_IN1  MPX5500DP output through the 20k/10k divider (4.7 V -> 3.13 V)
 *   PB0   inflate valve driver (VT307, normally closed; high = coil on = supply -> chamber)
 *   PB1   exhaust valve driver (VT307 wired normally open; high = coil on = exhaust CLOSED)
 *   PC13  on-board LED (active low): lit while a session streams
 *
 * The exhaust valve is wired normally open so that every state in which the MCU does not drive its pin (reset,
 * brown-out, hard fault, IWDG reset, a cut driver supply) is the vent; FW_EXHAUST (exhaust open) = pin low. */
#ifndef SOFTSMC_PINMAP_H
#define SOFTSMC_PINMAP_H

#define PIN_FLEX_PORT GPIOA_BASE
#define PIN_FLEX 0u
#define ADC_CH_FLEX 0u
#define PIN_PRESSURE_PORT GPIOA_BASE
#define PIN_PRESSURE 1u
#define ADC_CH_PRESSURE 1u
#define PIN_TX_PORT GPIOA_BASE
#define PIN_TX 9u
#define PIN_RX_PORT GPIOA_BASE
#define PIN_RX 10u
#define PIN_VALVE_PORT GPIOB_BASE
#define PIN_INFLATE 0u
#define PIN_EXHAUST 1u
#define EXHAUST_NORMALLY_OPEN 1
#define PIN_LED_PORT GPIOC_BASE
#define PIN_LED 13u

#define SYSCLK_HZ 72000000u
#define PCLK2_HZ 72000000u
#define BAUD 921600u

#endif
