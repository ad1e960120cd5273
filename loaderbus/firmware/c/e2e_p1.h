/*
 * End-to-end protection of loaderbus's proprietary groups, AUTOSAR E2E Profile 1 style
 * (the same rule as bus/e2e.py and the DBC's global comment): CRC-8 SAE J1850
 * (polynomial 0x1D, start 0x00, no final XOR) over the data id's low byte, its high
 * byte, then bytes 1..7; the alive counter in the low nibble of byte 1, 0..14.
 * The data ids come from the DBC: `loaderbus firmware-kit` writes them into
 * wheel_loader_e2e.h.
 */
#ifndef LOADERBUS_E2E_P1_H
#define LOADERBUS_E2E_P1_H

#include <stdint.h>

#define E2E_P1_COUNTER_MAX 14u

uint8_t e2e_p1_crc(uint16_t data_id, const uint8_t *data, uint8_t length);
/* Write `counter` into byte 1's low nibble, then the CRC into byte 0. */
void e2e_p1_protect(uint16_t data_id, uint8_t *data, uint8_t length, uint8_t counter);
/* 1 when byte 0 holds the CRC of the rest. */
int e2e_p1_check(uint16_t data_id, const uint8_t *data, uint8_t length);
/* The counter after `counter`: +1, 14 wraps to 0. */
uint8_t e2e_p1_next_counter(uint8_t counter);

#endif
