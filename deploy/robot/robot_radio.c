/* A robot's end of dynafleet's radio: seed1's 5-character command frames (docs/ROBOT_PROTOCOL.md).
 *
 * Portable C99 for a microcontroller: no allocation, no library. Call radio_byte() for every
 * character the UART receives (1200 bit/s, 8 data bits, even parity, 1 stop bit; drop the
 * characters with a parity or framing error before they get here) and radio_tick() from the main
 * loop; drive the motors with left_mrad_s and right_mrad_s (milliradians per second at the
 * wheel, positive forward). The robot stops by itself when its frames stop: no valid frame for
 * it (or a broadcast) for stop_after_ms.
 *
 * Frame: [0x80|robot or 0x9F] [64+q left] [64+q right] [flags: bit0 stop, bits1-6 counter]
 *        [(b0+b1+b2+b3) & 0x7F], q in -63..63 steps of 20/63 rad/s.
 *
 * Built with -DROBOT_RADIO_HOST_TEST it is a host program for tests/test_robot_reference.py:
 * argv: robot stop_after_ms; each stdin line "T_MS HEXBYTES" (bytes may be empty: a tick only)
 * prints "T_MS left_mrad_s right_mrad_s frames dropped skipped stops".
 */
#include <stdint.h>

#define RADIO_FRAME 5
#define RADIO_BROADCAST 0x9F
#define RADIO_MAX_STEP 63
#define RADIO_MAX_MRAD_S 20000L /* 20 rad/s over 63 steps */

struct radio {
    uint8_t robot;          /* this robot's address, 0..15 */
    uint32_t stop_after_ms; /* 1.5 round-robin periods: 1.5 * n * 55 / 1200 s */
    uint8_t buf[RADIO_FRAME];
    uint8_t len;
    int16_t left_mrad_s, right_mrad_s;
    uint32_t last_ms;       /* when the last valid frame for this robot came */
    uint8_t commanded;      /* a frame has come since power-up */
    uint32_t frames, dropped, skipped, stops;
};

void radio_init(struct radio *r, uint8_t robot, uint32_t stop_after_ms) {
    uint8_t i;
    uint8_t *p = (uint8_t *)r;
    for (i = 0; i < sizeof *r; i++) p[i] = 0;
    r->robot = robot;
    r->stop_after_ms = stop_after_ms;
}

static int16_t radio_speed(uint8_t b) {
    return (int16_t)(((int32_t)b - 64) * RADIO_MAX_MRAD_S / RADIO_MAX_STEP);
}

static void radio_frame(struct radio *r, uint32_t now_ms) {
    const uint8_t *b = r->buf;
    uint8_t sum = (uint8_t)((b[0] + b[1] + b[2] + b[3]) & 0x7F);
    if (sum != b[4] || b[1] == 0 || b[2] == 0 || (b[0] != RADIO_BROADCAST && (b[0] & 0x7F) > 15)) {
        r->dropped++;
        return;
    }
    if (b[0] == RADIO_BROADCAST) {          /* every robot: the emergency stop */
        r->left_mrad_s = r->right_mrad_s = 0;
        r->stops++;
    } else if ((b[0] & 0x0F) != r->robot) {
        return;                             /* another robot's frame */
    } else if (b[3] & 0x01) {
        r->left_mrad_s = r->right_mrad_s = 0;
    } else {
        r->left_mrad_s = radio_speed(b[1]);
        r->right_mrad_s = radio_speed(b[2]);
    }
    r->frames++;
    r->last_ms = now_ms;
    r->commanded = 1;
}

void radio_byte(struct radio *r, uint8_t c, uint32_t now_ms) {
    if (c & 0x80) {                         /* an address starts a frame */
        if (r->len > 0) r->dropped++;       /* the one before was cut short */
        r->buf[0] = c;
        r->len = 1;
        return;
    }
    if (r->len == 0) {                      /* lost our place: wait for an address */
        r->skipped++;
        return;
    }
    r->buf[r->len++] = c;
    if (r->len == RADIO_FRAME) {
        radio_frame(r, now_ms);
        r->len = 0;
    }
}

void radio_tick(struct radio *r, uint32_t now_ms) {
    if (r->commanded && (uint32_t)(now_ms - r->last_ms) > r->stop_after_ms) {
        r->left_mrad_s = r->right_mrad_s = 0; /* frames stopped: stop within one period */
    }
}

#ifdef ROBOT_RADIO_HOST_TEST
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int main(int argc, char **argv) {
    struct radio r;
    char line[4096];
    if (argc != 3) {
        fprintf(stderr, "usage: %s ROBOT STOP_AFTER_MS < lines\n", argv[0]);
        return 2;
    }
    radio_init(&r, (uint8_t)atoi(argv[1]), (uint32_t)strtoul(argv[2], NULL, 10));
    while (fgets(line, sizeof line, stdin)) {
        char *p = line, *end;
        uint32_t t = (uint32_t)strtoul(p, &end, 10);
        p = end;
        while (*p == ' ') p++;
        while (p[0] && p[1] && p[0] != '\n') {
            char hex[3] = {p[0], p[1], 0};
            radio_byte(&r, (uint8_t)strtoul(hex, NULL, 16), t);
            p += 2;
        }
        radio_tick(&r, t);
        printf("%lu %d %d %lu %lu %lu %lu\n", (unsigned long)t, r.left_mrad_s, r.right_mrad_s,
               (unsigned long)r.frames, (unsigned long)r.dropped, (unsigned long)r.skipped,
               (unsigned long)r.stops);
    }
    return 0;
}
#endif
