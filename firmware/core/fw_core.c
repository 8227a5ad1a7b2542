/* softsmc reference firmware core: the state machine of docs/protocol.md on one fw_t. */
#include "fw_core.h"

#include <string.h>

#include "fw_board_config.h"

const fw_conv_t FW_DEFAULT_CONV = {FW_PA_PER_COUNT_Q32, FW_OFFSET_PA_Q32};

/* fw_info_t is 20 x 32-bit fields (the Python binding relies on it) */
FW_STATIC_ASSERT(sizeof(fw_info_t) == 20u * 4u, info_layout);
FW_STATIC_ASSERT(FW_TX_SIZE >= 4u * FW_MAX_FRAME, tx_room);  /* an ack and a burst of events */

/* ------------------------------------------------------------------ conversions */
static int64_t div_floor(int64_t x, int64_t a) { return x >= 0 ? x / a : -((-x + a - 1) / a); }
static int64_t div_ceil(int64_t x, int64_t a) { return x >= 0 ? (x + a - 1) / a : -((-x) / a); }

static int32_t clamp_counts(int64_t c) {
    if (c < -1) return -1;
    if (c > 65536) return 65536;
    return (int32_t)c;
}

int32_t fw_counts_at_or_above(const fw_conv_t *c, int32_t pa) {
    return clamp_counts(div_ceil((int64_t)pa * ((int64_t)1 << 32) + c->offset_pa_q32, c->pa_per_count_q32));
}

int32_t fw_counts_at_or_below(const fw_conv_t *c, int32_t pa) {
    return clamp_counts(div_floor((int64_t)pa * ((int64_t)1 << 32) + c->offset_pa_q32, c->pa_per_count_q32));
}

int32_t fw_pa_floor(const fw_conv_t *c, int32_t counts) {
    return (int32_t)div_floor((int64_t)counts * c->pa_per_count_q32 - c->offset_pa_q32, (int64_t)1 << 32);
}

/* ------------------------------------------------------------------ output */
static void emit(fw_t *fw, uint8_t type, uint32_t t_us, const uint8_t *payload, uint8_t len) {
    uint8_t frame[FW_MAX_FRAME];
    size_t n = fw_encode(frame, type, fw->seq, t_us, payload, len);
    fw->seq = (uint16_t)(fw->seq + 1u);
    if (FW_TX_SIZE - fw->tx_len < n) {
        fw->tx_overflow++;
        return;
    }
    for (size_t i = 0; i < n; i++) {
        fw->tx[(fw->tx_head + fw->tx_len + i) % FW_TX_SIZE] = frame[i];
    }
    fw->tx_len = (uint16_t)(fw->tx_len + n);
    fw->tx_frames++;
}

size_t fw_tx(fw_t *fw, uint8_t *out, size_t cap) {
    size_t n = fw->tx_len < cap ? fw->tx_len : cap;
    for (size_t i = 0; i < n; i++) {
        out[i] = fw->tx[(fw->tx_head + i) % FW_TX_SIZE];
    }
    fw->tx_head = (uint16_t)((fw->tx_head + n) % FW_TX_SIZE);
    fw->tx_len = (uint16_t)(fw->tx_len - n);
    return n;
}

static void event_payload(uint8_t *p, uint16_t session, uint8_t code, uint32_t value) {
    fw_put16(p, session);
    p[2] = code;
    fw_put32(p + 3, value);
}

static void queue_event(fw_t *fw, uint8_t code, uint32_t value) {
    if (fw->ev_n < FW_EVENT_QUEUE) {
        fw->ev_code[fw->ev_n] = code;
        fw->ev_value[fw->ev_n] = value;
        fw->ev_n++;
    }
}

uint8_t fw_flags(const fw_t *fw) {
    uint8_t f = 0;
    if (fw->state != FW_RUN) f |= FW_FLAG_VENTED;
    if (fw->cause == FW_CAUSE_WATCHDOG) f |= FW_FLAG_WATCHDOG;
    if (fw->adc_fault) f |= FW_FLAG_ADC_FAULT;
    if (fw->loop_on) f |= FW_FLAG_PRESSURE_LOOP;
    if (fw->cause == FW_CAUSE_OVERPRESSURE) f |= FW_FLAG_OVERPRESSURE;
    if (fw->clamped) f |= FW_FLAG_CLAMPED;
    if (fw->host_vent) f |= FW_FLAG_HOST_VENT;
    return f;
}

static void flush_events(fw_t *fw);

static void send_sensor(fw_t *fw) {
    flush_events(fw);
    uint8_t p[FW_LEN_SENSOR];
    fw_put16(p, fw->session);
    fw_put16(p + 2, fw->last.flex_adc);
    fw_put16(p + 4, fw->last.pressure_adc);
    p[6] = fw->valves;
    p[7] = fw_flags(fw);
    fw_put16(p + 8, fw->ack_seq);
    emit(fw, FW_T_SENSOR, fw->t_us, p, FW_LEN_SENSOR);
    fw->adc_fault = 0;
}

static void send_status(fw_t *fw) {
    uint8_t p[FW_LEN_STATUS];
    fw_put16(p, fw->session);
    p[2] = fw->state;
    p[3] = (uint8_t)FW_PROTOCOL_VERSION;
    p[4] = fw_flags(fw);
    emit(fw, FW_T_STATUS, fw->uptime_ms * 1000u, p, FW_LEN_STATUS);
}

/* ------------------------------------------------------------------ state machine */
static void vent(fw_t *fw, uint8_t cause) {
    if (cause == FW_CAUSE_HOST_VENT || cause == FW_CAUSE_HOST_STOP) {
        fw->host_vent = 1;
    }
    if (fw->state == FW_RUN) {
        fw->state = FW_LATCHED;
        fw->cause = cause;
        queue_event(fw, FW_EV_VENTED, cause);
    }
    fw->loop_on = 0;
    fw->clamped = 0;
    fw->valves = FW_VENTED_VALVES;
}

static void flush_events(fw_t *fw) {
    for (uint8_t i = 0; i < fw->ev_n; i++) {  /* EVENTs carry the T_US of the SENSOR they precede */
        uint8_t p[FW_LEN_EVENT];
        event_payload(p, fw->session, fw->ev_code[i], fw->ev_value[i]);
        emit(fw, FW_T_EVENT, fw->t_us, p, FW_LEN_EVENT);
    }
    fw->ev_n = 0;
}

static void stop(fw_t *fw) {
    if (fw->state == FW_RUN) {
        vent(fw, FW_CAUSE_HOST_STOP);
    }
    fw->state = FW_IDLE;
}

void fw_init(fw_t *fw, const fw_conv_t *conv) {
    memset(fw, 0, sizeof *fw);
    fw->conv = conv ? *conv : FW_DEFAULT_CONV;
    fw_decoder_init(&fw->dec);
    fw->state = FW_IDLE;
    fw->cause = FW_CAUSE_NONE;
    fw->valves = FW_VENTED_VALVES;
    fw->next_status_ms = FW_STATUS_PERIOD_MS;
    uint8_t p[FW_LEN_EVENT];
    event_payload(p, 0, FW_EV_BOOT, FW_PROTOCOL_VERSION);
    emit(fw, FW_T_EVENT, 0, p, FW_LEN_EVENT);
}

static void start_ack(fw_t *fw, uint8_t version, uint8_t status, const uint8_t *start_payload) {
    uint8_t p[FW_LEN_START_ACK];
    memcpy(p, start_payload, FW_LEN_START_ACK);
    p[0] = version;
    p[1] = status;
    emit(fw, FW_T_START_ACK, 0, p, FW_LEN_START_ACK);
}

static void on_start(fw_t *fw, const fw_frame_t *f) {
    const uint8_t *p = f->payload;
    uint8_t version = p[0];
    uint16_t session = fw_get16(p + 2);
    uint16_t rate = fw_get16(p + 4);
    uint16_t wd = fw_get16(p + 6);
    uint32_t p_max = fw_get32(p + 8);
    uint32_t p_abort = fw_get32(p + 12);
    stop(fw);  /* any START first ends what runs: vented, not streaming */
    fw->ev_n = 0;  /* the old session's EVENTs are not the new one's */
    fw->seq = 0;
    fw->next_status_ms = fw->uptime_ms + FW_STATUS_PERIOD_MS;
    if (version != FW_PROTOCOL_VERSION) {
        start_ack(fw, (uint8_t)FW_PROTOCOL_VERSION, FW_ACK_VERSION, p);
        return;
    }
    int ok = rate >= FW_RATE_MIN && rate <= FW_RATE_MAX && wd >= FW_WATCHDOG_MIN_MS && wd <= FW_WATCHDOG_MAX_MS
             && p_max > 0u && p_max <= p_abort && p_abort <= FW_P_ABORT_CEILING_PA && session != 0u;
    if (!ok) {
        start_ack(fw, version, FW_ACK_LIMITS, p);
        return;
    }
    fw->state = FW_RUN;
    fw->cause = FW_CAUSE_NONE;
    fw->valves = FW_VENTED_VALVES;  /* vented, not latched, until the first command */
    fw->loop_on = fw->clamped = fw->adc_fault = fw->host_vent = 0;
    fw->session = session;
    fw->rate_hz = rate;
    fw->watchdog_ms = wd;
    fw->p_max_pa = p_max;
    fw->p_abort_pa = p_abort;
    fw->abort_counts = fw_counts_at_or_above(&fw->conv, (int32_t)p_abort);
    fw->t_ms = 0;
    fw->t_us = 0;
    fw->last_host_ms = 0;
    fw->period_us = 1000000u / rate;
    fw->phase_us = 0;
    fw->ev_n = 0;
    start_ack(fw, version, FW_ACK_OK, p);
    /* v2.1: the readings it enforces, so that the host can check its conversion is the board's */
    int32_t c_max = fw_counts_at_or_above(&fw->conv, (int32_t)p_max);
    uint8_t ev[FW_LEN_EVENT];
    event_payload(ev, session, FW_EV_LIMITS,
                  ((uint32_t)fw->abort_counts & 0xFFFFu) | (((uint32_t)c_max & 0xFFFFu) << 16));
    emit(fw, FW_T_EVENT, 0, ev, FW_LEN_EVENT);
}

static void on_frame(void *ctx, const fw_frame_t *f) {
    fw_t *fw = (fw_t *)ctx;
    fw->ack_seq = f->seq;          /* every valid host frame sets ack_seq ... */
    fw->last_host_ms = fw->t_ms;   /* ... and feeds the watchdog */
    if (f->type == FW_T_START) {
        on_start(fw, f);
        return;
    }
    if (fw->state == FW_IDLE) {
        return;  /* only START is acted on */
    }
    switch (f->type) {
    case FW_T_STOP:
        fw->host_vent = 1;
        /* v2.1: the queued EVENTs and VENTED(2) (from RUN) with the session's clock, then the STATUS that
         * acknowledges the STOP (IDLE, the stopped session, its flags) */
        stop(fw);
        flush_events(fw);
        send_status(fw);
        fw->next_status_ms = fw->uptime_ms + FW_STATUS_PERIOD_MS;
        break;
    case FW_T_VALVES:
        if (fw->state == FW_RUN) {
            fw->loop_on = 0;
            fw->clamped = 0;
            fw->valves = (uint8_t)(f->payload[0] & (FW_INFLATE | FW_EXHAUST));
        }
        break;
    case FW_T_PRESSURE:
        if (fw->state == FW_RUN) {
            uint32_t sp = fw_get32(f->payload);
            uint16_t band = fw_get16(f->payload + 4);
            fw->clamped = 0;
            if (sp > fw->p_max_pa) {
                sp = fw->p_max_pa;
                fw->clamped = 1;
            }
            fw->lo_counts = fw_counts_at_or_above(&fw->conv, (int32_t)sp - (int32_t)band);
            fw->hi_counts = fw_counts_at_or_below(&fw->conv, (int32_t)sp + (int32_t)band);
            fw->loop_on = 1;
        }
        break;
    case FW_T_VENT:
        vent(fw, FW_CAUSE_HOST_VENT);
        break;
    default:  /* HEARTBEAT, or a board frame type: ack_seq and the watchdog only */
        break;
    }
}

void fw_rx(fw_t *fw, const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n; i++) {
        fw_decoder_byte(&fw->dec, data[i], on_frame, fw);
    }
}

uint8_t fw_tick_1ms(fw_t *fw, const fw_inputs_t *in) {
    fw->uptime_ms++;
    fw->last = *in;
    if (in->adc_fault) fw->adc_fault = 1;
    if (fw->state == FW_IDLE) {
        if ((int32_t)(fw->uptime_ms - fw->next_status_ms) >= 0) {
            send_status(fw);
            fw->next_status_ms += FW_STATUS_PERIOD_MS;
        }
        return fw->valves;
    }
    fw->t_ms++;
    fw->t_us += 1000u;
    if (fw->state == FW_RUN) {
        uint32_t silent = fw->t_ms - fw->last_host_ms;
        if (silent > fw->watchdog_ms) {
            queue_event(fw, FW_EV_WATCHDOG, silent);
            vent(fw, FW_CAUSE_WATCHDOG);
        } else if ((int32_t)in->pressure_adc >= fw->abort_counts) {
            int32_t pa = fw_pa_floor(&fw->conv, in->pressure_adc);
            queue_event(fw, FW_EV_OVERPRESSURE, (uint32_t)(pa > 0 ? pa : 0));
            vent(fw, FW_CAUSE_OVERPRESSURE);
        } else if (in->estop) {
            vent(fw, FW_CAUSE_INTERNAL);
        } else if (fw->loop_on) {
            int32_t c = in->pressure_adc;
            fw->valves = c < fw->lo_counts ? FW_INFLATE : (c > fw->hi_counts ? FW_EXHAUST : 0u);
        }
    }
    fw->phase_us += 1000u;
    if (fw->phase_us >= fw->period_us) {
        fw->phase_us -= fw->period_us;
        send_sensor(fw);
    }
    return fw->valves;
}

uint8_t fw_valves(const fw_t *fw) { return fw->valves; }

size_t fw_state_size(void) { return sizeof(fw_t); }

void fw_info(const fw_t *fw, fw_info_t *i) {
    i->state = fw->state;
    i->cause = fw->cause;
    i->valves = fw->valves;
    i->flags = fw_flags(fw);
    i->session = fw->session;
    i->seq = fw->seq;
    i->ack_seq = fw->ack_seq;
    i->t_ms = fw->t_ms;
    i->t_us = fw->t_us;
    i->uptime_ms = fw->uptime_ms;
    i->rx_frames = fw->dec.frames;
    i->rx_crc_errors = fw->dec.crc_errors;
    i->rx_bad_header = fw->dec.bad_header;
    i->tx_frames = fw->tx_frames;
    i->tx_overflow = fw->tx_overflow;
    i->abort_counts = fw->abort_counts;
    i->lo_counts = fw->lo_counts;
    i->hi_counts = fw->hi_counts;
    i->loop_on = fw->loop_on;
    i->clamped = fw->clamped;
}
