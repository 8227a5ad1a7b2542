/* The mini F103 rig's pressure channel, compiled into the firmware (data/configs/twin.toml [adc] and
 * [pressure_sensor]: 12-bit ADC at v_ref 3.3 V; MPX5500DP, Vout = Vs (0.0018 P[kPa] + 0.04), Vs 5 V, through a
 * 0.6667 divider). p[Pa] = counts * 1000 v_ref / (4095 divider Vs sensitivity) - 1000 offset / sensitivity.
 * tests/firmware/test_ccore.py checks both constants against the twin's conversion (study.experiment.rig.sensors). */
#ifndef FW_BOARD_CONFIG_H
#define FW_BOARD_CONFIG_H

/* 134.3034... Pa per count and 22222.2... Pa, times 2^32, rounded */
#define FW_PA_PER_COUNT_Q32 576828792944LL
#define FW_OFFSET_PA_Q32 95443717688889LL

#endif
