/* softsmc rig protocol (docs/protocol.md): wire constants, CRC-16/CCITT-FALSE, frame encoder, stream decoder.
 * C99, hardware-independent, no heap. All integers on the wire are little-endian. */
#ifndef FW_PROTO_H
#define FW_PROTO_H

#include <stddef.h>
#include <stdint.h>

/* protocol v2.1: major in the high nibble, minor in the low one (a v2 board sends 2) */
#define FW_PROTOCOL_VERSION 0x21u

#define FW_SOF0 0xA5u
#define FW_SOF1 0x5Au
#define FW_HEADER_SIZE 10u   /* SOF(2) LEN(1) TYPE(1) SEQ(2) T_US(4) */
#define FW_CRC_SIZE 2u
#define FW_MAX_PAYLOAD 32u
#define FW_MAX_FRAME (FW_HEADER_SIZE + FW_MAX_PAYLOAD + FW_CRC_SIZE)

/* C99 compile-time check (no _Static_assert before C11): a negative array size fails the build */
#define FW_STATIC_ASSERT(cond, name) typedef char fw_static_assert_##name[(cond) ? 1 : -1]

/* frame types */
enum {
    FW_T_SENSOR = 0x01, FW_T_EVENT = 0x02, FW_T_HEARTBEAT = 0x03, FW_T_START_ACK = 0x04, FW_T_STATUS = 0x05,
    FW_T_START = 0x10, FW_T_STOP = 0x11, FW_T_VALVES = 0x12, FW_T_PRESSURE = 0x13, FW_T_VENT = 0x14
};

/* payload sizes (LEN must equal them) */
#define FW_LEN_SENSOR 10u
#define FW_LEN_EVENT 7u
#define FW_LEN_HEARTBEAT 0u
#define FW_LEN_START_ACK 16u
#define FW_LEN_STATUS 5u
#define FW_LEN_START 16u
#define FW_LEN_STOP 0u
#define FW_LEN_VALVES 1u
#define FW_LEN_PRESSURE 6u
#define FW_LEN_VENT 0u

/* valve bits */
#define FW_INFLATE 0x01u
#define FW_EXHAUST 0x02u
#define FW_VENTED_VALVES FW_EXHAUST

/* SENSOR / STATUS flags */
#define FW_FLAG_VENTED 0x01u
#define FW_FLAG_WATCHDOG 0x02u
#define FW_FLAG_ADC_FAULT 0x04u
#define FW_FLAG_PRESSURE_LOOP 0x08u
#define FW_FLAG_OVERPRESSURE 0x10u
#define FW_FLAG_CLAMPED 0x20u
#define FW_FLAG_HOST_VENT 0x40u

/* EVENT codes and VENTED causes */
/* FW_EV_LIMITS (v2.1): right after an accepted START_ACK, value = c_abort | c_max << 16, the first readings at
 * or above p_abort and p_max by the board's conversion */
enum { FW_EV_BOOT = 1, FW_EV_WATCHDOG = 2, FW_EV_BAD_FRAMES = 3, FW_EV_OVERPRESSURE = 4, FW_EV_VENTED = 5,
       FW_EV_LIMITS = 6 };
enum { FW_CAUSE_NONE = 0, FW_CAUSE_HOST_VENT = 1, FW_CAUSE_HOST_STOP = 2, FW_CAUSE_WATCHDOG = 3,
       FW_CAUSE_OVERPRESSURE = 4, FW_CAUSE_INTERNAL = 5 };
/* START_ACK status */
enum { FW_ACK_OK = 0, FW_ACK_VERSION = 1, FW_ACK_LIMITS = 2 };
/* board states (STATUS.state) */
enum { FW_IDLE = 0, FW_RUN = 1, FW_LATCHED = 2 };

FW_STATIC_ASSERT(FW_HEADER_SIZE + FW_LEN_SENSOR + FW_CRC_SIZE == 22u, sensor_frame);
FW_STATIC_ASSERT(FW_LEN_START == 1u + 1u + 2u + 2u + 2u + 4u + 4u, start);
FW_STATIC_ASSERT(FW_LEN_START_ACK == FW_LEN_START, start_ack);
FW_STATIC_ASSERT(FW_LEN_EVENT == 2u + 1u + 4u, event);
FW_STATIC_ASSERT(FW_LEN_SENSOR == 2u + 2u + 2u + 1u + 1u + 2u, sensor);
FW_STATIC_ASSERT(FW_LEN_STATUS == 2u + 1u + 1u + 1u, status);
FW_STATIC_ASSERT(FW_LEN_PRESSURE == 4u + 2u, pressure);
FW_STATIC_ASSERT(FW_MAX_FRAME == 44u, max_frame);

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor; "123456789" -> 0x29B1 */
uint16_t fw_crc16(const uint8_t *p, size_t n, uint16_t crc);

/* little-endian helpers */
static inline void fw_put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void fw_put32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static inline uint16_t fw_get16(const uint8_t *p) { return (uint16_t)(p[0] | (uint16_t)(p[1] << 8)); }
static inline uint32_t fw_get32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* Encode one frame into out (at least FW_HEADER_SIZE + len + FW_CRC_SIZE bytes); returns its size. */
size_t fw_encode(uint8_t *out, uint8_t type, uint16_t seq, uint32_t t_us, const uint8_t *payload, uint8_t len);

/* The payload size of a known frame type, or -1 for an unknown type. */
int fw_payload_len(uint8_t type);

/* One decoded, CRC-checked frame. */
typedef struct {
    uint8_t type;
    uint8_t len;
    uint16_t seq;
    uint32_t t_us;
    uint8_t payload[FW_MAX_PAYLOAD];
} fw_frame_t;

/* Streaming decoder with the resynchronisation of docs/protocol.md: a rejected frame (bad CRC, unknown TYPE,
 * LEN not matching TYPE) is dropped and the search for the next SOF starts one byte after the rejected SOF. */
typedef struct {
    uint8_t buf[FW_MAX_FRAME];
    uint8_t n;
    uint32_t frames;
    uint32_t crc_errors;
    uint32_t bad_header;
    uint32_t discarded;
} fw_decoder_t;

void fw_decoder_init(fw_decoder_t *d);
typedef void (*fw_frame_cb)(void *ctx, const fw_frame_t *f);
/* Feed one byte; every valid frame it completes is handed to cb (a byte can complete more than one after a
 * rejection: the bytes kept for resynchronisation may hold a whole frame). */
void fw_decoder_byte(fw_decoder_t *d, uint8_t byte, fw_frame_cb cb, void *ctx);

#endif
