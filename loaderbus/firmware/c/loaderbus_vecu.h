/*
 * loaderbus virtual ECU interface, version 1.
 *
 * Firmware compiled for the host as a shared library exports these four functions;
 * `loaderbus vecu LIB.so --node NAME` loads it and runs it as that node on any
 * python-can bus, in lock-step or in real time. The host calls, from one thread:
 *
 *   lb_vecu_api_version()      once, before anything else: must return LB_VECU_API_VERSION;
 *   lb_vecu_init(send, host)   once: keep `send` and `host`; return 0 when ready;
 *   lb_vecu_receive(frame)     for every frame on the bus not sent by this firmware,
 *                              in bus order (the frame is valid during the call only);
 *   lb_vecu_step(elapsed_ms)   when `elapsed_ms` of time have passed (the bus's tick in
 *                              lock-step, the wall clock in real time); the firmware sends
 *                              its frames from inside this call through `send(host, frame)`.
 *
 * The host handles the simulation's own lock-step protocol (SIM_TICK / SIM_TICK_ACK);
 * the firmware never sees SIM_TICK and never sends SIM_TICK_ACK.
 */
#ifndef LOADERBUS_VECU_H
#define LOADERBUS_VECU_H

#include <stdint.h>

#define LB_VECU_API_VERSION 1

typedef struct {
    uint32_t id;       /* 29-bit identifier when extended, else 11-bit */
    uint8_t extended;  /* 1: 29-bit identifier */
    uint8_t dlc;       /* bytes of data used, 0..8 */
    uint8_t data[8];
} lb_frame;

typedef void (*lb_send_fn)(void *host, const lb_frame *frame);

int lb_vecu_api_version(void);
int lb_vecu_init(lb_send_fn send, void *host);
void lb_vecu_receive(const lb_frame *frame);
void lb_vecu_step(uint32_t elapsed_ms);

#endif
