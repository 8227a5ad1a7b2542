/* Unit tests of firmware/core: docs/protocol.md's test vectors byte for byte and the state machine. Each failed
 * check prints its line; fw_run_tests returns the failure count (the QEMU runner's exit code). */
#include "test_core.h"

#include <string.h>

#include "../core/fw_core.h"

static int failures;
static int checks;

static void put_uint(unsigned long v) {
    char buf[24];
    int i = (int)sizeof buf - 1;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v && i > 0);
    test_write(buf + i);
}

#define CHECK(cond)                                  \
    do {                                             \
        checks++;                                    \
        if (!(cond)) {                               \
            failures++;                              \
            test_write("FAIL line ");                \
            put_uint((unsigned long)__LINE__);       \
            test_write(": " #cond "\n");             \
        }                                            \
    } while (0)

/* ------------------------------------------------------------------ helpers */
typedef struct {
    fw_frame_t f[32];
    int n;
} frames_t;

static void collect(void *ctx, const fw_frame_t *f) {
    frames_t *fs = (frames_t *)ctx;
    if (fs->n < 32) fs->f[fs->n++] = *f;
}

static int drain(fw_t *fw, uint8_t *raw, size_t cap, frames_t *out) {
    size_t n = fw_tx(fw, raw, cap);
    fw_decoder_t d;
    fw_decoder_init(&d);
    out->n = 0;
    for (size_t i = 0; i < n; i++) fw_decoder_byte(&d, raw[i], collect, out);
    return (int)n;
}

static void host(fw_t *fw, uint8_t type, uint16_t seq, const uint8_t *payload, uint8_t len) {
    uint8_t frame[FW_MAX_FRAME];
    size_t n = fw_encode(frame, type, seq, 0, payload, len);
    fw_rx(fw, frame, n);
}

static void start_payload(uint8_t *p, uint8_t version, uint16_t session, uint16_t rate, uint16_t wd,
                          uint32_t p_max, uint32_t p_abort) {
    p[0] = version;
    p[1] = 0;
    fw_put16(p + 2, session);
    fw_put16(p + 4, rate);
    fw_put16(p + 6, wd);
    fw_put32(p + 8, p_max);
    fw_put32(p + 12, p_abort);
}

static void ticks(fw_t *fw, int n, uint16_t flex, uint16_t pressure) {
    fw_inputs_t in = {flex, pressure, 0, 0};
    for (int i = 0; i < n; i++) fw_tick_1ms(fw, &in);
}

static fw_t fw;
static uint8_t raw[FW_TX_SIZE];
static frames_t fr;

/* docs/protocol.md, worked examples */
static const uint8_t START[] = {0xa5, 0x5a, 0x10, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x21, 0x00, 0x34, 0x12,
                                0xc8, 0x00, 0x64, 0x00, 0xa0, 0x86, 0x01, 0x00, 0xd0, 0xfb, 0x01, 0x00, 0x1f, 0x80};
static const uint8_t START_ACK[] = {0xa5, 0x5a, 0x10, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x21, 0x00, 0x34,
                                    0x12, 0xc8, 0x00, 0x64, 0x00, 0xa0, 0x86, 0x01, 0x00, 0xd0, 0xfb, 0x01, 0x00,
                                    0x64, 0x34};
static const uint8_t BOOT[] = {0xa5, 0x5a, 0x07, 0x02, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
                               0x00, 0x00, 0x01, 0x21, 0x00, 0x00, 0x00, 0x3d, 0x2b};
static const uint8_t STATUS[] = {0xa5, 0x5a, 0x05, 0x05, 0x01, 0x00, 0x20, 0xa1, 0x07,
                                 0x00, 0x00, 0x00, 0x00, 0x21, 0x01, 0x5e, 0xe4};
static const uint8_t SENSOR[] = {0xa5, 0x5a, 0x0a, 0x01, 0x01, 0x00, 0x88, 0x13, 0x00, 0x00, 0x34,
                                 0x12, 0xdc, 0x05, 0xfa, 0x00, 0x01, 0x00, 0x06, 0x00, 0x2b, 0x99};
static const uint8_t PRESSURE_60K[] = {0xa5, 0x5a, 0x06, 0x13, 0x2b, 0x00, 0xc8, 0xf5, 0x01,
                                       0x00, 0x60, 0xea, 0x00, 0x00, 0xe8, 0x03, 0x5a, 0x78};

static void test_crc(void) {
    CHECK(fw_crc16((const uint8_t *)"123456789", 9, 0xFFFFu) == 0x29B1u);
    CHECK(fw_crc16((const uint8_t *)"", 0, 0xFFFFu) == 0xFFFFu);
}

static void test_boot_status_start(void) {
    fw_init(&fw, 0);
    int n = drain(&fw, raw, sizeof raw, &fr);
    CHECK(n == (int)sizeof BOOT && memcmp(raw, BOOT, sizeof BOOT) == 0);
    ticks(&fw, 499, 0, 0);
    CHECK(drain(&fw, raw, sizeof raw, &fr) == 0);
    ticks(&fw, 1, 0, 0);
    n = drain(&fw, raw, sizeof raw, &fr);
    CHECK(n == (int)sizeof STATUS && memcmp(raw, STATUS, sizeof STATUS) == 0);
    fw_rx(&fw, START, sizeof START);
    n = drain(&fw, raw, sizeof raw, &fr);
    CHECK(n == (int)sizeof START_ACK + 19 && memcmp(raw, START_ACK, sizeof START_ACK) == 0);
    /* v2.1: EVENT LIMITS, SEQ 1, T_US 0: 130 kPa trips at reading 1134, 100 kPa is reading 911 */
    CHECK(fr.n == 2 && fr.f[1].type == FW_T_EVENT && fr.f[1].seq == 1u && fr.f[1].t_us == 0u);
    CHECK(fr.n == 2 && fr.f[1].payload[2] == FW_EV_LIMITS && fw_get32(fr.f[1].payload + 3) == (1134u | 911u << 16));
    CHECK(fw.state == FW_RUN && fw_valves(&fw) == FW_EXHAUST && fw_flags(&fw) == 0u);
    uint8_t bits = FW_INFLATE;
    host(&fw, FW_T_VALVES, 6, &bits, 1);
    CHECK(fw_valves(&fw) == FW_INFLATE);
    ticks(&fw, 4, 1500, 250);
    CHECK(drain(&fw, raw, sizeof raw, &fr) == 0);
    ticks(&fw, 1, 1500, 250);
    n = drain(&fw, raw, sizeof raw, &fr);
    /* the doc's SENSOR example is SEQ 1; v2.1's EVENT LIMITS took SEQ 1, so this one is SEQ 2, else the same */
    uint8_t want[sizeof SENSOR];
    fw_encode(want, FW_T_SENSOR, 2, 5000, SENSOR + 10, 10);
    CHECK(n == (int)sizeof SENSOR && memcmp(raw, want, sizeof SENSOR) == 0);
    CHECK(memcmp(raw + 6, SENSOR + 6, 14) == 0);
}

static void started(uint32_t p_max, uint32_t p_abort) {
    uint8_t p[FW_LEN_START];
    fw_init(&fw, 0);
    start_payload(p, 0x21, 0x1234, 200, 100, p_max, p_abort);
    host(&fw, FW_T_START, 0, p, FW_LEN_START);
    drain(&fw, raw, sizeof raw, &fr);
}

static void test_refusals(void) {
    static const uint32_t bad[][4] = {
        {0, 100, 100000, 130000}, {2000, 100, 100000, 130000}, {200, 0, 100000, 130000},
        {200, 5001, 100000, 130000}, {200, 100, 0, 130000}, {200, 100, 140000, 130000},
        {200, 100, 100000, 250000}};
    for (unsigned i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        uint8_t p[FW_LEN_START];
        started(100000, 130000);
        start_payload(p, 0x21, 7, (uint16_t)bad[i][0], (uint16_t)bad[i][1], bad[i][2], bad[i][3]);
        host(&fw, FW_T_START, 0, p, FW_LEN_START);
        drain(&fw, raw, sizeof raw, &fr);
        CHECK(fr.n == 1 && fr.f[0].type == FW_T_START_ACK && fr.f[0].payload[1] == FW_ACK_LIMITS);
        CHECK(fr.f[0].seq == 0u && memcmp(fr.f[0].payload + 2, p + 2, 14) == 0);
        CHECK(fw.state == FW_IDLE && fw_valves(&fw) == FW_EXHAUST);
    }
    uint8_t p[FW_LEN_START];
    start_payload(p, 0x21, 0, 200, 100, 100000, 130000);  /* v2.1: session 0 ("no session") is refused */
    host(&fw, FW_T_START, 0, p, FW_LEN_START);
    drain(&fw, raw, sizeof raw, &fr);
    CHECK(fr.n == 1 && fr.f[0].payload[1] == FW_ACK_LIMITS && fr.f[0].t_us == 0u && fw.state == FW_IDLE);
    start_payload(p, 2, 7, 200, 100, 100000, 130000);  /* a v2 host */
    host(&fw, FW_T_START, 0, p, FW_LEN_START);
    drain(&fw, raw, sizeof raw, &fr);
    CHECK(fr.n == 1 && fr.f[0].payload[0] == 0x21u && fr.f[0].payload[1] == FW_ACK_VERSION && fw.state == FW_IDLE);
    CHECK(fr.f[0].seq == 0u && fr.f[0].t_us == 0u);
}

static void test_watchdog(void) {
    started(100000, 130000);
    ticks(&fw, 100, 2000, 300);
    CHECK(fw.state == FW_RUN);
    ticks(&fw, 1, 2000, 300);  /* 101 ms without a host frame */
    CHECK(fw.state == FW_LATCHED && fw_valves(&fw) == FW_EXHAUST);
    CHECK(fw_flags(&fw) == (FW_FLAG_VENTED | FW_FLAG_WATCHDOG));
    ticks(&fw, 4, 2000, 300);
    drain(&fw, raw, sizeof raw, &fr);
    int ev = -1;
    for (int i = 0; i < fr.n; i++) if (fr.f[i].type == FW_T_EVENT && ev < 0) ev = i;
    CHECK(ev >= 0 && fr.f[ev].payload[2] == FW_EV_WATCHDOG && fw_get32(fr.f[ev].payload + 3) == 101u);
    CHECK(ev >= 0 && fr.f[ev + 1].payload[2] == FW_EV_VENTED && fw_get32(fr.f[ev + 1].payload + 3) == 3u);
    CHECK(ev >= 0 && fr.f[ev + 2].type == FW_T_SENSOR && fr.f[ev + 2].t_us == fr.f[ev].t_us);
    CHECK(ev >= 0 && fr.f[ev + 1].seq == (uint16_t)(fr.f[ev].seq + 1u));
    uint8_t bits = FW_INFLATE;
    host(&fw, FW_T_VALVES, 9, &bits, 1);  /* the latch ignores commands but acknowledges them */
    CHECK(fw_valves(&fw) == FW_EXHAUST && fw.ack_seq == 9u);
}

static void test_p_abort(void) {
    started(100000, 130000);
    int32_t c = fw.abort_counts;
    CHECK(fw_pa_floor(&fw.conv, c) >= 130000 && fw_pa_floor(&fw.conv, c - 1) < 130000);
    host(&fw, FW_T_HEARTBEAT, 1, 0, 0);
    ticks(&fw, 1, 2000, (uint16_t)(c - 1));
    CHECK(fw.state == FW_RUN);
    ticks(&fw, 1, 2000, (uint16_t)c);
    CHECK(fw.state == FW_LATCHED && fw_flags(&fw) == (FW_FLAG_VENTED | FW_FLAG_OVERPRESSURE));
    ticks(&fw, 3, 2000, 300);
    drain(&fw, raw, sizeof raw, &fr);
    CHECK(fr.n == 3 && fr.f[0].payload[2] == FW_EV_OVERPRESSURE
          && fw_get32(fr.f[0].payload + 3) == (uint32_t)fw_pa_floor(&fw.conv, c));
    CHECK(fr.n == 3 && fw_get32(fr.f[1].payload + 3) == FW_CAUSE_OVERPRESSURE);
    /* only START clears the latch */
    host(&fw, FW_T_VENT, 2, 0, 0);
    CHECK(fw.state == FW_LATCHED && fw.cause == FW_CAUSE_OVERPRESSURE);
}

static void test_pressure_loop(void) {
    started(100000, 130000);
    fw_rx(&fw, PRESSURE_60K, sizeof PRESSURE_60K);  /* 60 kPa +- 1 kPa */
    CHECK(fw.loop_on && !fw.clamped && fw.ack_seq == 0x2bu);
    int32_t lo = fw.lo_counts, hi = fw.hi_counts;
    CHECK(fw_pa_floor(&fw.conv, lo) >= 59000 - 1 && fw_pa_floor(&fw.conv, lo - 1) < 59000);
    CHECK(fw_pa_floor(&fw.conv, hi) <= 61000 && fw_pa_floor(&fw.conv, hi + 1) >= 61000);
    ticks(&fw, 1, 0, (uint16_t)(lo - 1));
    CHECK(fw_valves(&fw) == FW_INFLATE);
    ticks(&fw, 1, 0, (uint16_t)lo);
    CHECK(fw_valves(&fw) == 0u);
    ticks(&fw, 1, 0, (uint16_t)hi);
    CHECK(fw_valves(&fw) == 0u);
    ticks(&fw, 1, 0, (uint16_t)(hi + 1));
    CHECK(fw_valves(&fw) == FW_EXHAUST);
    CHECK(fw_flags(&fw) == FW_FLAG_PRESSURE_LOOP);
    uint8_t p[6];
    fw_put32(p, 150000);
    fw_put16(p + 4, 500);
    host(&fw, FW_T_PRESSURE, 3, p, 6);  /* above p_max: clamped */
    CHECK(fw.clamped && fw_flags(&fw) == (FW_FLAG_PRESSURE_LOOP | FW_FLAG_CLAMPED));
    CHECK(fw.hi_counts == fw_counts_at_or_below(&fw.conv, 100500));
    uint8_t bits = FW_EXHAUST | FW_INFLATE;
    host(&fw, FW_T_VALVES, 4, &bits, 1);  /* VALVES leaves pressure mode */
    CHECK(!fw.loop_on && !fw.clamped && fw_valves(&fw) == (FW_EXHAUST | FW_INFLATE));
}

static void test_vent_stop(void) {
    started(100000, 130000);
    host(&fw, FW_T_VENT, 1, 0, 0);
    CHECK(fw.state == FW_LATCHED && fw_flags(&fw) == (FW_FLAG_VENTED | FW_FLAG_HOST_VENT));
    ticks(&fw, 5, 0, 300);
    drain(&fw, raw, sizeof raw, &fr);
    CHECK(fr.n == 2 && fr.f[0].payload[2] == FW_EV_VENTED && fw_get32(fr.f[0].payload + 3) == FW_CAUSE_HOST_VENT);
    CHECK(fr.n == 2 && fr.f[1].type == FW_T_SENSOR && fw_get16(fr.f[1].payload + 8) == 1u);
    host(&fw, FW_T_STOP, 2, 0, 0);
    CHECK(fw.state == FW_IDLE);
    drain(&fw, raw, sizeof raw, &fr);
    CHECK(fr.n == 1 && fr.f[0].type == FW_T_STATUS && fw_get16(fr.f[0].payload) == 0x1234u
          && fr.f[0].payload[2] == FW_IDLE);
    ticks(&fw, 100, 0, 300);  /* IDLE: no SENSOR */
    CHECK(drain(&fw, raw, sizeof raw, &fr) == 0);
    /* STOP from RUN: EVENT VENTED(2) with the session's clock, then the STATUS that acknowledges it */
    started(100000, 130000);
    ticks(&fw, 7, 0, 300);
    drain(&fw, raw, sizeof raw, &fr);
    host(&fw, FW_T_STOP, 3, 0, 0);
    drain(&fw, raw, sizeof raw, &fr);
    CHECK(fr.n == 2 && fr.f[0].type == FW_T_EVENT && fr.f[0].payload[2] == FW_EV_VENTED
          && fw_get32(fr.f[0].payload + 3) == FW_CAUSE_HOST_STOP && fr.f[0].t_us == 7000u);
    CHECK(fr.n == 2 && fr.f[1].type == FW_T_STATUS && fr.f[1].seq == (uint16_t)(fr.f[0].seq + 1u)
          && fr.f[1].payload[4] == (FW_FLAG_VENTED | FW_FLAG_HOST_VENT) && fw_get16(fr.f[1].payload) == 0x1234u);
    ticks(&fw, 499, 0, 300);
    CHECK(drain(&fw, raw, sizeof raw, &fr) == 0);
    ticks(&fw, 1, 0, 300);  /* then every 0.5 s */
    CHECK(drain(&fw, raw, sizeof raw, &fr) > 0 && fr.n == 1 && fr.f[0].type == FW_T_STATUS);
}

static void test_decoder_resync(void) {
    fw_decoder_t d;
    fw_decoder_init(&d);
    uint8_t buf[80];
    frames_t got = {.n = 0};
    uint8_t bits = 1;
    size_t n = fw_encode(buf, FW_T_VALVES, 5, 0, &bits, 1);
    buf[n - 1] ^= 0x01u;  /* bad CRC */
    size_t m = fw_encode(buf + n, FW_T_VALVES, 6, 0, &bits, 1);
    const uint8_t junk[] = {0xa5, 0xa5, 0x5a, 0xff, 0x11};  /* a SOF with an impossible LEN */
    for (size_t i = 0; i < sizeof junk; i++) fw_decoder_byte(&d, junk[i], collect, &got);
    for (size_t i = 0; i < n + m; i++) fw_decoder_byte(&d, buf[i], collect, &got);
    CHECK(got.n == 1 && got.f[0].seq == 6u && d.crc_errors == 1u && d.bad_header == 1u);
}

static void test_overflow(void) {
    started(100000, 130000);
    fw_inputs_t in = {0, 300, 0, 0};
    for (int i = 0; i < 500; i++) {  /* nobody drains: 100 SENSOR frames, the buffer holds 23 */
        host(&fw, FW_T_HEARTBEAT, (uint16_t)i, 0, 0);
        fw_tick_1ms(&fw, &in);
    }
    CHECK(fw.tx_overflow == 100u - FW_TX_SIZE / 22u && fw.seq == 102u);  /* ack, LIMITS, 100 SENSOR */
}

static void test_conversion(void) {
    fw_conv_t c = FW_DEFAULT_CONV;
    /* 134.30 Pa per count, -22222 Pa at 0 counts: 0 Pa between counts 165 and 166 */
    CHECK(fw_pa_floor(&c, 0) == -22223 && fw_counts_at_or_above(&c, 0) == 166);
    CHECK(fw_pa_floor(&c, 1000) == 112081);
    CHECK(fw_counts_at_or_above(&c, 130000) == 1134 && fw_counts_at_or_below(&c, 130000) == 1133);
    /* a set-point below its band reaches negative pressures (UBSan found a shift of a negative value here) */
    CHECK(fw_counts_at_or_above(&c, -1000) == 159 && fw_counts_at_or_below(&c, -1000) == 158);
    CHECK(fw_counts_at_or_above(&c, -30000) == -1 && fw_counts_at_or_below(&c, -30000) == -1);
}

int fw_run_tests(void) {
    failures = checks = 0;
    test_crc();
    test_boot_status_start();
    test_refusals();
    test_watchdog();
    test_p_abort();
    test_pressure_loop();
    test_vent_stop();
    test_decoder_resync();
    test_overflow();
    test_conversion();
#ifdef FW_TEST_FORCE_FAIL
    CHECK(FW_TEST_FORCE_FAIL == 0); /* the runners' exit status must be the failure count */
    CHECK(FW_TEST_FORCE_FAIL == 0);
#endif
    put_uint((unsigned long)checks);
    test_write(" checks, ");
    put_uint((unsigned long)failures);
    test_write(" failed\n");
    return failures;
}
