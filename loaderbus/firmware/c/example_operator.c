/*
 * Example OPERATOR firmware for the loaderbus virtual ECU host: a scripted manoeuvre.
 *
 *   engine up  neutral, brake on, throttle 60 % until EEC1 reports 1 200 rpm (or 5 s);
 *   forward    gear 1 forward, brake off, throttle 40 % for 4 s;
 *   stop       neutral, throttle 0, brake on for 2 s;
 *   lift       bucket raised (lift lever full, throttle 70 %) for 4 s;
 *   lower      bucket lowered (lift lever full down, throttle 30 %) for 4 s;
 *   hold       neutral, brake on, levers in neutral, from then on.
 *
 * Built with the kit (`loaderbus firmware-kit -o DIR --build`): the DBC's generated
 * pack/unpack code (with --use-round), the E2E Profile 1 helper and the kit header (data
 * ids, cycle times, unused bits sent as 1). Sends MACHINE_CONTROLS and BJM1 at
 * MACHINE_CONTROLS' cycle time (BJM1 has the same in the DBC).
 */
#include <string.h>

#include "e2e_p1.h"
#include "loaderbus_vecu.h"
#include "wheel_loader.h"
#include "wheel_loader_kit.h"

enum stage { ENGINE_UP, FORWARD, STOP, LIFT, LOWER, HOLD };

static lb_send_fn send_frame;
static void *host;
static uint32_t now_ms;
static uint32_t stage_since_ms;
static uint32_t since_sent_ms;
static enum stage stage;
static double engine_rpm;
static uint8_t controls_counter;

int lb_vecu_api_version(void) { return LB_VECU_API_VERSION; }

int lb_vecu_init(lb_send_fn send, void *host_context) {
    send_frame = send;
    host = host_context;
    now_ms = stage_since_ms = 0u;
    since_sent_ms = WHEEL_LOADER_MACHINE_CONTROLS_CYCLE_TIME_MS; /* send at the first step */
    stage = ENGINE_UP;
    engine_rpm = 0.0;
    controls_counter = 0u;
    return send_frame == NULL ? 1 : 0;
}

void lb_vecu_receive(const lb_frame *frame) {
    if (frame->extended && frame->id == WHEEL_LOADER_EEC1_FRAME_ID &&
        frame->dlc == WHEEL_LOADER_EEC1_LENGTH) {
        struct wheel_loader_eec1_t eec1;
        if (wheel_loader_eec1_unpack(&eec1, frame->data, frame->dlc) == 0) {
            engine_rpm = wheel_loader_eec1_engine_speed_decode(eec1.engine_speed);
        }
    }
}

static void next_stage(enum stage to) {
    stage = to;
    stage_since_ms = now_ms;
}

static void advance(void) {
    uint32_t in_stage = now_ms - stage_since_ms;
    switch (stage) {
    case ENGINE_UP:
        if (engine_rpm >= 1200.0 || in_stage >= 5000u) next_stage(FORWARD);
        break;
    case FORWARD:
        if (in_stage >= 4000u) next_stage(STOP);
        break;
    case STOP:
        if (in_stage >= 2000u) next_stage(LIFT);
        break;
    case LIFT:
        if (in_stage >= 4000u) next_stage(LOWER);
        break;
    case LOWER:
        if (in_stage >= 4000u) next_stage(HOLD);
        break;
    case HOLD:
        break;
    }
}

static void send_packed(uint32_t id, uint8_t *data, const uint8_t *unused) {
    lb_frame frame;
    frame.id = id;
    frame.extended = 1u;
    frame.dlc = 8u;
    wheel_loader_kit_fill_unused(data, unused, 8u);
    memcpy(frame.data, data, 8u);
    send_frame(host, &frame);
}

static void send_controls(void) {
    struct wheel_loader_machine_controls_t c;
    uint8_t data[8];
    double throttle = 0.0, brake = 100.0;
    uint8_t direction = 0u; /* NEUTRAL */
    switch (stage) {
    case ENGINE_UP: throttle = 60.0; break;
    case FORWARD: throttle = 40.0; brake = 0.0; direction = 1u; break;
    case LIFT: throttle = 70.0; break;
    case LOWER: throttle = 30.0; break;
    default: break;
    }
    memset(&c, 0, sizeof c);
    c.direction = direction;
    c.kick_down = 0u;
    c.throttle_request = wheel_loader_machine_controls_throttle_request_encode(throttle);
    c.service_brake = wheel_loader_machine_controls_service_brake_encode(brake);
    c.steering_lever = wheel_loader_machine_controls_steering_lever_encode(0.0);
    c.gear_request = 1u; /* GEAR_1 */
    /* the levers of this tick's BJM1, echoed here under the E2E CRC (BJM1 has none): the
     * plant obeys BJM1 only while the two agree */
    c.lift_lever_echo = wheel_loader_machine_controls_lift_lever_echo_encode(
        stage == LIFT ? 100.0 : stage == LOWER ? -100.0 : 0.0);
    c.tilt_lever_echo = wheel_loader_machine_controls_tilt_lever_echo_encode(0.0);
    wheel_loader_machine_controls_pack(data, &c, sizeof data);
    wheel_loader_kit_fill_unused(data, wheel_loader_machine_controls_unused_mask, 8u);
    e2e_p1_protect(WHEEL_LOADER_MACHINE_CONTROLS_E2E_DATA_ID, data, 8u, controls_counter);
    controls_counter = e2e_p1_next_counter(controls_counter);
    send_packed(WHEEL_LOADER_MACHINE_CONTROLS_FRAME_ID, data,
                wheel_loader_machine_controls_unused_mask);
}

static void send_levers(void) {
    struct wheel_loader_bjm1_t j;
    uint8_t data[8];
    int lift = stage == LIFT ? 1 : stage == LOWER ? -1 : 0; /* +1 raise: the back side */
    memset(&j, 0, sizeof j);
    j.x_axis_neutral_status = 1u; /* IN_NEUTRAL */
    j.y_axis_neutral_status = lift == 0 ? 1u : 0u;
    j.y_axis_back_status = lift > 0 ? 1u : 0u;
    j.y_axis_forward_status = lift < 0 ? 1u : 0u;
    j.y_axis_position = wheel_loader_bjm1_y_axis_position_encode(lift == 0 ? 0.0 : 100.0);
    wheel_loader_bjm1_pack(data, &j, sizeof data);
    send_packed(WHEEL_LOADER_BJM1_FRAME_ID, data, wheel_loader_bjm1_unused_mask);
}

void lb_vecu_step(uint32_t elapsed_ms) {
    now_ms += elapsed_ms;
    since_sent_ms += elapsed_ms;
    advance();
    if (since_sent_ms >= WHEEL_LOADER_MACHINE_CONTROLS_CYCLE_TIME_MS) {
        since_sent_ms = 0u;
        send_controls();
        send_levers();
    }
}
