/* softsmc reference firmware core (docs/protocol.md, "The board's state machine").
 *
 * Hardware-independent C99: one state struct (fw_t), no heap, no registers. The HAL feeds the bytes received
 * from the host (fw_rx), calls fw_tick_1ms once per millisecond with the ADC readings of that millisecond,
 * drives the valve bits it returns, and sends what fw_tx hands out. The same code runs on the STM32F103, under
 * QEMU and, built as a host shared library, inside the Python emulator and twin (study/experiment/rig/ccore.py). */
#ifndef FW_CORE_H
#define FW_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "fw_proto.h"

/* the firmware's own bounds on START's values (never wider than docs/protocol.md's) */
#define FW_RATE_MIN 1u
#define FW_RATE_MAX 1000u          /* one SENSOR per 1 ms tick at most */
#define FW_WATCHDOG_MIN_MS 10u
#define FW_WATCHDOG_MAX_MS 5000u
#define FW_P_ABORT_CEILING_PA 200000u
#define FW_STATUS_PERIOD_MS 500u
#define FW_TX_SIZE 512u
#define FW_EVENT_QUEUE 8u

/* Pressure channel: p_pa(counts) = (counts * pa_per_count_q32 - offset_pa_q32) / 2^32 (linear transfer function
 * of the sensor, its divider and the ADC). The board compares raw counts against thresholds computed once from
 * START/PRESSURE, so it enforces exactly the Pa values it echoed, as this conversion maps them. */
typedef struct {
    int64_t pa_per_count_q32;
    int64_t offset_pa_q32;
} fw_conv_t;

/* What the HAL measured in this millisecond. */
typedef struct {
    uint16_t flex_adc;      /* 12-bit counts */
    uint16_t pressure_adc;  /* 12-bit counts */
    uint8_t adc_fault;      /* a conversion failed or overran */
    uint8_t estop;          /* the board's own reason to vent (an emergency-stop input, a firmware fault) */
} fw_inputs_t;

typedef struct {
    fw_conv_t conv;
    fw_decoder_t dec;
    uint8_t state;        /* FW_IDLE / FW_RUN / FW_LATCHED */
    uint8_t cause;        /* FW_CAUSE_*: why the latch is set (NONE after power-up) */
    uint8_t valves;       /* the driven valve bits */
    uint8_t loop_on;      /* PRESSURE mode */
    uint8_t clamped;      /* the active set-point was clamped to p_max */
    uint8_t adc_fault;    /* an ADC fault since the last SENSOR */
    uint8_t host_vent;    /* v2.1: a host VENT/STOP frame arrived this session (it set the latch or found it set) */
    uint16_t session;
    uint16_t seq;
    uint16_t ack_seq;
    uint16_t rate_hz;
    uint16_t watchdog_ms;
    uint32_t p_max_pa;
    uint32_t p_abort_pa;
    int32_t abort_counts;  /* the smallest reading at or above p_abort */
    int32_t lo_counts;     /* PRESSURE: inflate below this reading */
    int32_t hi_counts;     /* PRESSURE: exhaust above this reading */
    uint32_t t_ms;         /* ms since START */
    uint32_t t_us;         /* T_US of streamed frames (since START, wraps) */
    uint32_t uptime_ms;    /* ms since power-up (STATUS T_US) */
    uint32_t last_host_ms; /* t_ms of the last valid host frame */
    uint32_t period_us;
    uint32_t phase_us;
    uint32_t next_status_ms;
    fw_inputs_t last;
    uint8_t ev_code[FW_EVENT_QUEUE];
    uint32_t ev_value[FW_EVENT_QUEUE];
    uint8_t ev_n;
    uint8_t tx[FW_TX_SIZE];
    uint16_t tx_head;
    uint16_t tx_len;
    uint32_t tx_frames;
    uint32_t tx_overflow;  /* frames lost on a full output buffer (their SEQ is skipped: the host sees a gap) */
} fw_t;

/* Observation for tests and the Python binding (one flat struct of uint32, in this order). */
typedef struct {
    uint32_t state, cause, valves, flags, session, seq, ack_seq, t_ms, t_us, uptime_ms;
    uint32_t rx_frames, rx_crc_errors, rx_bad_header, tx_frames, tx_overflow;
    int32_t abort_counts, lo_counts, hi_counts;
    uint32_t loop_on, clamped;
} fw_info_t;

/* Power-up: IDLE and vented, EVENT BOOT queued for sending. conv NULL: the compiled board defaults. */
void fw_init(fw_t *fw, const fw_conv_t *conv);
/* Bytes received from the host (any split). */
void fw_rx(fw_t *fw, const uint8_t *data, size_t n);
/* One millisecond elapsed; in: the readings now. Returns the valve bits to drive. */
uint8_t fw_tick_1ms(fw_t *fw, const fw_inputs_t *in);
/* The valve bits driven now (a VALVES or VENT frame changes them between ticks). */
uint8_t fw_valves(const fw_t *fw);
/* Move up to cap pending output bytes into out; returns how many. */
size_t fw_tx(fw_t *fw, uint8_t *out, size_t cap);
/* Flags byte of SENSOR/STATUS now. */
uint8_t fw_flags(const fw_t *fw);
void fw_info(const fw_t *fw, fw_info_t *info);
/* size of fw_t, for bindings that allocate it */
size_t fw_state_size(void);

/* conversions (counts <-> Pa with fw->conv) */
int32_t fw_counts_at_or_above(const fw_conv_t *c, int32_t pa);  /* smallest counts with p(counts) >= pa */
int32_t fw_counts_at_or_below(const fw_conv_t *c, int32_t pa);  /* largest counts with p(counts) <= pa */
int32_t fw_pa_floor(const fw_conv_t *c, int32_t counts);        /* floor(p(counts)) */

extern const fw_conv_t FW_DEFAULT_CONV;

#endif
