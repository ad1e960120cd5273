#include "e2e_p1.h"

static uint8_t crc_step(uint8_t crc, uint8_t byte) {
    crc ^= byte;
    for (int bit = 0; bit < 8; ++bit) {
        unsigned shifted = (unsigned)crc << 1;
        crc = (uint8_t)((crc & 0x80u) ? (shifted ^ 0x1Du) : shifted);
    }
    return crc;
}

uint8_t e2e_p1_crc(uint16_t data_id, const uint8_t *data, uint8_t length) {
    uint8_t crc = 0x00u;
    crc = crc_step(crc, (uint8_t)(data_id & 0xFFu));
    crc = crc_step(crc, (uint8_t)(data_id >> 8));
    for (uint8_t i = 1; i < length; ++i) {
        crc = crc_step(crc, data[i]);
    }
    return crc;
}

void e2e_p1_protect(uint16_t data_id, uint8_t *data, uint8_t length, uint8_t counter) {
    data[1] = (uint8_t)((data[1] & 0xF0u) | (counter & 0x0Fu));
    data[0] = e2e_p1_crc(data_id, data, length);
}

int e2e_p1_check(uint16_t data_id, const uint8_t *data, uint8_t length) {
    return length >= 2 && data[0] == e2e_p1_crc(data_id, data, length);
}

uint8_t e2e_p1_next_counter(uint8_t counter) {
    return (uint8_t)(counter >= E2E_P1_COUNTER_MAX ? 0u : counter + 1u);
}
