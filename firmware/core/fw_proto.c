/* softsmc rig protocol: CRC, encoder, decoder (docs/protocol.md, "Frame"). */
#include "fw_proto.h"

#include <string.h>

/* CRC-16/CCITT-FALSE a byte at a time without a table: with x = (crc >> 8) ^ byte and x ^= x >> 4 (the
 * polynomial 0x1021 = x^12 + x^5 + 1 folds the high nibble back in), the eight shift-and-xor steps of the bitwise
 * form collapse to crc = (crc << 8) ^ (x << 12) ^ (x << 5) ^ x. About ten ALU instructions per byte on the
 * Cortex-M3 instead of ~90 for the bit loop, and no table in flash (whose wait states a lookup would pay). */
uint16_t fw_crc16(const uint8_t *p, size_t n, uint16_t crc) {
    while (n--) {
        uint16_t x = (uint16_t)(((crc >> 8) ^ *p++) & 0xFFu);
        x = (uint16_t)(x ^ (x >> 4));
        crc = (uint16_t)((crc << 8) ^ (x << 12) ^ (x << 5) ^ x);
    }
    return crc;
}

size_t fw_encode(uint8_t *out, uint8_t type, uint16_t seq, uint32_t t_us, const uint8_t *payload, uint8_t len) {
    out[0] = FW_SOF0;
    out[1] = FW_SOF1;
    out[2] = len;
    out[3] = type;
    fw_put16(out + 4, seq);
    fw_put32(out + 6, t_us);
    if (len) {
        memcpy(out + FW_HEADER_SIZE, payload, len);
    }
    uint16_t crc = fw_crc16(out + 2, (size_t)(FW_HEADER_SIZE - 2u + len), 0xFFFFu);
    fw_put16(out + FW_HEADER_SIZE + len, crc);
    return FW_HEADER_SIZE + (size_t)len + FW_CRC_SIZE;
}

int fw_payload_len(uint8_t type) {
    switch (type) {
    case FW_T_SENSOR: return FW_LEN_SENSOR;
    case FW_T_EVENT: return FW_LEN_EVENT;
    case FW_T_HEARTBEAT: return FW_LEN_HEARTBEAT;
    case FW_T_START_ACK: return FW_LEN_START_ACK;
    case FW_T_STATUS: return FW_LEN_STATUS;
    case FW_T_START: return FW_LEN_START;
    case FW_T_STOP: return FW_LEN_STOP;
    case FW_T_VALVES: return FW_LEN_VALVES;
    case FW_T_PRESSURE: return FW_LEN_PRESSURE;
    case FW_T_VENT: return FW_LEN_VENT;
    default: return -1;
    }
}

void fw_decoder_init(fw_decoder_t *d) { memset(d, 0, sizeof *d); }

static void skip(fw_decoder_t *d, uint8_t k) {
    memmove(d->buf, d->buf + k, (size_t)(d->n - k));
    d->n = (uint8_t)(d->n - k);
    d->discarded += k;
}

void fw_decoder_byte(fw_decoder_t *d, uint8_t byte, fw_frame_cb cb, void *ctx) {
    d->buf[d->n++] = byte;
    for (;;) {
        /* drop everything before the first SOF; a lone trailing 0xA5 may be the first half of one */
        while (d->n && !(d->buf[0] == FW_SOF0 && (d->n == 1 || d->buf[1] == FW_SOF1))) {
            skip(d, 1);
        }
        if (d->n < FW_HEADER_SIZE) {
            return;
        }
        uint8_t len = d->buf[2];
        int want = fw_payload_len(d->buf[3]);
        if (len > FW_MAX_PAYLOAD || want < 0 || (uint8_t)want != len) {
            d->bad_header++;
            skip(d, 1);
            continue;
        }
        uint8_t total = (uint8_t)(FW_HEADER_SIZE + len + FW_CRC_SIZE);
        if (d->n < total) {
            return;
        }
        uint16_t crc = fw_crc16(d->buf + 2, (size_t)(FW_HEADER_SIZE - 2u + len), 0xFFFFu);
        if (crc != fw_get16(d->buf + FW_HEADER_SIZE + len)) {
            d->crc_errors++;
            skip(d, 1);
            continue;
        }
        fw_frame_t f;
        f.type = d->buf[3];
        f.len = len;
        f.seq = fw_get16(d->buf + 4);
        f.t_us = fw_get32(d->buf + 6);
        memcpy(f.payload, d->buf + FW_HEADER_SIZE, len);
        memmove(d->buf, d->buf + total, (size_t)(d->n - total));
        d->n = (uint8_t)(d->n - total);
        d->frames++;
        cb(ctx, &f);
    }
}
