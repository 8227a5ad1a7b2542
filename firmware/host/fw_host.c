/* Host-only glue of the Python binding (study/rig/ccore.py): one foreign call per millisecond.
 *
 * Not part of the board's image: it only composes the core's own calls (fw_tick_1ms, then fw_tx) so that the
 * binding pays ctypes' per-call cost once a tick instead of three times (tick, valves, tx). */
#include "../core/fw_core.h"

/* adc: flex counts | pressure counts << 16; flags: bit 0 ADC fault, bit 1 emergency stop. One fw_tick_1ms with
 * those readings, then fw_tx of what is pending into out (at most cap bytes). Returns the valve bits it drives |
 * the number of bytes written << 8. */
uint32_t fw_host_tick_tx(fw_t *fw, uint32_t adc, uint32_t flags, uint8_t *out, uint32_t cap) {
    fw_inputs_t in;
    in.flex_adc = (uint16_t)(adc & 0xFFFFu);
    in.pressure_adc = (uint16_t)(adc >> 16);
    in.adc_fault = (uint8_t)(flags & 1u);
    in.estop = (uint8_t)((flags >> 1) & 1u);
    uint8_t valves = fw_tick_1ms(fw, &in);
    size_t n = fw_tx(fw, out, cap);
    return (uint32_t)valves | ((uint32_t)n << 8);
}

/* bytes received from the host, then fw_tx of what is pending. Returns the valve bits | bytes written << 8. */
uint32_t fw_host_rx_tx(fw_t *fw, const uint8_t *data, uint32_t n, uint8_t *out, uint32_t cap) {
    fw_rx(fw, data, n);
    size_t m = fw_tx(fw, out, cap);
    return (uint32_t)fw_valves(fw) | ((uint32_t)m << 8);
}
