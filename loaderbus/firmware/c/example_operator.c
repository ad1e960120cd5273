/*
 * Example OPERATOR firmware for the loaderbus virtual ECU host: a scripted manoeuvre, as a
 * conforming OPERATOR node (`loaderbus conformance --role operator` passes it).
 *
 *   engine up  neutral, brake on, throttle 60 % until EEC1 reports 1 200 rpm (or 5 s);
 *   forward    gear 1 forward, brake off, throttle 40 % for 4 s;
 *   stop       neutral, throttle 0, brake on for 2 s;
 *   lift       bucket raised (lift lever full, throttle 70 %) for 4 s;
 *   lower      bucket lowered (lift lever full down, throttle 30 %) for 4 s;
 *   hold       neutral, brake on, levers in neutral, from then on.
 *
 * Machine state: the firmware reads EEC1 (the engine speed the script waits for). The
 * script starts at the first valid EEC1; before it the firmware waits (neutral, full
 * service brake, no throttle, levers neutral) without a fault, as a J1939 node reports no
 * timeout of a message it has never received. When no valid EEC1 has come for longer
 * than WHEEL_LOADER_KIT_STALE_CYCLES x its cycle time (10 x 20 ms = 200 ms: the Python
 * operator's rule, bus/codec.py) it waits the same way, the script's clock stopped, and
 * reports MACHINE_STATE_LOST in DM1_OPERATOR; when EEC1 returns the fault clears and the
 * interrupted step of the script goes on.
 *
 * Sends every message the DBC gives the OPERATOR node, each at its DBC cycle time
 * (the generated ..._CYCLE_TIME_MS): MACHINE_CONTROLS (E2E), BJM1, OPERATOR_STATUS (E2E)
 * and DM1_OPERATOR (every second, and at once when the fault comes or goes, at most one
 * change a second, J1939-73). SIM_TICK_ACK is the host's (loaderbus_vecu.h).
 * OPERATOR_STATUS.Phase says what the firmware does: WAITING_FOR_MACHINE while it waits
 * for the machine's state, P0_INITIALISATION while it runs the engine up (the paper's
 * phase 0 brings the engine to about 1 200 rpm), FINISHED once it holds at the end, and
 * NOT_AVAILABLE in between (driving, stopping, lifting and lowering are no phase of the
 * loading cycle); CycleCount 0 (it loads nothing), AimX 0 (it aims at nothing).
 *
 * Built with the kit (`loaderbus firmware -o DIR --build`): the DBC's generated
 * pack/unpack code (with --use-round), the E2E Profile 1 helper and the kit header (data
 * ids, cycle times, unused bits sent as 1, the staleness limit, the trouble codes).
 */
#include <string.h>

#include "e2e_p1.h"
#include "loaderbus_vecu.h"
#include "wheel_loader.h"
#include "wheel_loader_kit.h"

/* J1939: a message is its PGN and source address at any priority (bits 26..28). */
#define J1939_PRIORITY_MASK 0x1C000000u
/* Machine state older than this is lost. */
#define STATE_TIMEOUT_MS (WHEEL_LOADER_KIT_STALE_CYCLES * WHEEL_LOADER_EEC1_CYCLE_TIME_MS)
/* J1939-73: at most one state change of a DTC a second in DM1. */
#define DM1_CHANGE_INTERVAL_MS 1000u
/* DM1's occurrence count saturates here (127 = not available). */
#define OCCURRENCES_MAX 126u

enum stage { ENGINE_UP, FORWARD, STOP, LIFT, LOWER, HOLD };

/* When a message is next due: at the first step, then every cycle time after it. */
struct schedule {
    uint32_t cycle_ms;
    uint32_t next_ms;
    int started;
};

/* What the operator's hands and feet command this tick. */
struct controls {
    double throttle, brake; /* % */
    uint8_t direction;      /* MACHINE_CONTROLS.Direction */
    int lift;               /* -1 lower, 0 neutral, +1 raise, full lever */
};

static lb_send_fn send_frame;
static void *host;
static uint32_t now_ms;
static uint32_t in_stage_ms; /* the script's clock: runs only while machine state is there */
static enum stage stage;
static double engine_rpm;

static int state_seen;        /* a valid EEC1 has come since init */
static int state_arrived;     /* one came since the last step */
static uint32_t state_at_ms;  /* the step after it, when the last one came */
static int state_lost;        /* seen, then missing for longer than STATE_TIMEOUT_MS */
static uint32_t losses;       /* episodes of state_lost, DM1's occurrence count */

static int dm1_sent_lost;     /* the fault as the last DM1 sent reported it */
static int dm1_changed;       /* a change of the fault has been sent ... */
static uint32_t dm1_change_ms; /* ... at this time */

static uint8_t controls_counter, status_counter;
static struct schedule controls_due, levers_due, status_due, dm1_due;

int lb_vecu_api_version(void) { return LB_VECU_API_VERSION; }

static void schedule_init(struct schedule *s, uint32_t cycle_ms) {
    s->cycle_ms = cycle_ms;
    s->next_ms = 0u;
    s->started = 0;
}

/* Whether the message is due at now_ms (absolute deadlines: no drift; wrap-safe). */
static int schedule_due(struct schedule *s) {
    if (!s->started) {
        s->started = 1;
        s->next_ms = now_ms;
    }
    if ((int32_t)(now_ms - s->next_ms) < 0) return 0;
    s->next_ms += s->cycle_ms;
    if ((int32_t)(now_ms - s->next_ms) >= 0) s->next_ms = now_ms + s->cycle_ms; /* no burst */
    return 1;
}

int lb_vecu_init(lb_send_fn send, void *host_context) {
    send_frame = send;
    host = host_context;
    now_ms = in_stage_ms = 0u;
    stage = ENGINE_UP;
    engine_rpm = 0.0;
    state_seen = state_arrived = state_lost = 0;
    state_at_ms = losses = 0u;
    dm1_sent_lost = dm1_changed = 0;
    dm1_change_ms = 0u;
    controls_counter = status_counter = 0u;
    schedule_init(&controls_due, WHEEL_LOADER_MACHINE_CONTROLS_CYCLE_TIME_MS);
    schedule_init(&levers_due, WHEEL_LOADER_BJM1_CYCLE_TIME_MS);
    schedule_init(&status_due, WHEEL_LOADER_OPERATOR_STATUS_CYCLE_TIME_MS);
    schedule_init(&dm1_due, WHEEL_LOADER_DM1_OPERATOR_CYCLE_TIME_MS);
    return send_frame == NULL ? 1 : 0;
}

static int is_message(const lb_frame *frame, uint32_t frame_id, uint8_t length) {
    return frame->extended && frame->dlc == length &&
           (frame->id & ~J1939_PRIORITY_MASK) == (frame_id & ~J1939_PRIORITY_MASK);
}

void lb_vecu_receive(const lb_frame *frame) {
    if (is_message(frame, WHEEL_LOADER_EEC1_FRAME_ID, WHEEL_LOADER_EEC1_LENGTH)) {
        struct wheel_loader_eec1_t eec1;
        /* a speed outside the DBC's range (J1939's error or not available) is no state */
        if (wheel_loader_eec1_unpack(&eec1, frame->data, frame->dlc) == 0 &&
            wheel_loader_eec1_engine_speed_is_in_range(eec1.engine_speed)) {
            engine_rpm = wheel_loader_eec1_engine_speed_decode(eec1.engine_speed);
            state_seen = state_arrived = 1;
        }
    }
}

static void next_stage(enum stage to) {
    stage = to;
    in_stage_ms = 0u;
}

static void advance(void) {
    switch (stage) {
    case ENGINE_UP:
        if (engine_rpm >= 1200.0 || in_stage_ms >= 5000u) next_stage(FORWARD);
        break;
    case FORWARD:
        if (in_stage_ms >= 4000u) next_stage(STOP);
        break;
    case STOP:
        if (in_stage_ms >= 2000u) next_stage(LIFT);
        break;
    case LIFT:
        if (in_stage_ms >= 4000u) next_stage(LOWER);
        break;
    case LOWER:
        if (in_stage_ms >= 4000u) next_stage(HOLD);
        break;
    case HOLD:
        break;
    }
}

/* Neutral, no throttle, full service brake, levers neutral: while there is no state. */
static struct controls waiting(void) {
    struct controls c = {0.0, 100.0, WHEEL_LOADER_MACHINE_CONTROLS_DIRECTION_NEUTRAL_CHOICE, 0};
    return c;
}

static struct controls scripted(void) {
    struct controls c = waiting();
    switch (stage) {
    case ENGINE_UP: c.throttle = 60.0; break;
    case FORWARD:
        c.throttle = 40.0;
        c.brake = 0.0;
        c.direction = WHEEL_LOADER_MACHINE_CONTROLS_DIRECTION_FORWARD_CHOICE;
        break;
    case LIFT: c.throttle = 70.0; c.lift = 1; break;
    case LOWER: c.throttle = 30.0; c.lift = -1; break;
    default: break;
    }
    return c;
}

static uint8_t phase(int fresh) {
    if (!fresh) return WHEEL_LOADER_OPERATOR_STATUS_PHASE_WAITING_FOR_MACHINE_CHOICE;
    switch (stage) {
    case ENGINE_UP: return WHEEL_LOADER_OPERATOR_STATUS_PHASE_P0_INITIALISATION_CHOICE;
    case HOLD: return WHEEL_LOADER_OPERATOR_STATUS_PHASE_FINISHED_CHOICE;
    default: return WHEEL_LOADER_OPERATOR_STATUS_PHASE_NOT_AVAILABLE_CHOICE;
    }
}

/* Unused bits to 1 (J1939), then, for a protected message, counter and CRC; send. */
static void send_packed(uint32_t id, uint8_t *data, uint8_t length, const uint8_t *unused,
                        uint16_t data_id, uint8_t *counter) {
    lb_frame frame;
    wheel_loader_kit_fill_unused(data, unused, length);
    if (counter != NULL) {
        e2e_p1_protect(data_id, data, length, *counter);
        *counter = e2e_p1_next_counter(*counter);
    }
    frame.id = id;
    frame.extended = 1u;
    frame.dlc = length;
    memset(frame.data, 0, sizeof frame.data);
    memcpy(frame.data, data, length);
    send_frame(host, &frame);
}

static void send_controls(const struct controls *k) {
    struct wheel_loader_machine_controls_t c;
    uint8_t data[WHEEL_LOADER_MACHINE_CONTROLS_LENGTH];
    double lever = 100.0 * k->lift;
    memset(&c, 0, sizeof c);
    c.direction = k->direction;
    c.kick_down = WHEEL_LOADER_MACHINE_CONTROLS_KICK_DOWN_OFF_CHOICE;
    c.throttle_request = wheel_loader_machine_controls_throttle_request_encode(k->throttle);
    c.service_brake = wheel_loader_machine_controls_service_brake_encode(k->brake);
    c.steering_lever = wheel_loader_machine_controls_steering_lever_encode(0.0);
    c.gear_request = WHEEL_LOADER_MACHINE_CONTROLS_GEAR_REQUEST_GEAR_1_CHOICE;
    /* the levers of this tick's BJM1, echoed here under the E2E CRC (BJM1 has none): the
     * plant obeys BJM1 only while the two agree */
    c.lift_lever_echo = wheel_loader_machine_controls_lift_lever_echo_encode(lever);
    c.tilt_lever_echo = wheel_loader_machine_controls_tilt_lever_echo_encode(0.0);
    wheel_loader_machine_controls_pack(data, &c, sizeof data);
    send_packed(WHEEL_LOADER_MACHINE_CONTROLS_FRAME_ID, data, sizeof data,
                wheel_loader_machine_controls_unused_mask,
                WHEEL_LOADER_MACHINE_CONTROLS_E2E_DATA_ID, &controls_counter);
}

static void send_levers(const struct controls *k) {
    struct wheel_loader_bjm1_t j;
    uint8_t data[WHEEL_LOADER_BJM1_LENGTH];
    memset(&j, 0, sizeof j);
    j.x_axis_neutral_status = WHEEL_LOADER_BJM1_X_AXIS_NEUTRAL_STATUS_IN_NEUTRAL_CHOICE;
    j.y_axis_neutral_status = (uint8_t)(k->lift == 0); /* +1 raise: the back side */
    j.y_axis_back_status = (uint8_t)(k->lift > 0);
    j.y_axis_forward_status = (uint8_t)(k->lift < 0);
    j.y_axis_position = wheel_loader_bjm1_y_axis_position_encode(k->lift == 0 ? 0.0 : 100.0);
    wheel_loader_bjm1_pack(data, &j, sizeof data);
    send_packed(WHEEL_LOADER_BJM1_FRAME_ID, data, sizeof data, wheel_loader_bjm1_unused_mask,
                0u, NULL);
}

static void send_status(int fresh) {
    struct wheel_loader_operator_status_t s;
    uint8_t data[WHEEL_LOADER_OPERATOR_STATUS_LENGTH];
    memset(&s, 0, sizeof s);
    s.phase = phase(fresh);
    s.cycle_count = 0u;
    s.aim_x = wheel_loader_operator_status_aim_x_encode(0.0);
    wheel_loader_operator_status_pack(data, &s, sizeof data);
    send_packed(WHEEL_LOADER_OPERATOR_STATUS_FRAME_ID, data, sizeof data,
                wheel_loader_operator_status_unused_mask,
                WHEEL_LOADER_OPERATOR_STATUS_E2E_DATA_ID, &status_counter);
}

/* DM1_OPERATOR: MACHINE_STATE_LOST (amber lamp on) while lost, else no fault. */
static void send_dm1(void) {
    struct wheel_loader_dm1_operator_t d;
    uint8_t data[WHEEL_LOADER_DM1_OPERATOR_LENGTH];
    memset(&d, 0, sizeof d); /* SPN 0: no active fault, lamps off, conversion method 0 */
    if (state_lost) {
        d.amber_warning_lamp_status =
            WHEEL_LOADER_DM1_OPERATOR_AMBER_WARNING_LAMP_STATUS_ON_CHOICE;
        d.dtc1_spn_low = (uint16_t)(WHEEL_LOADER_DTC_MACHINE_STATE_LOST_SPN & 0xFFFFu);
        d.dtc1_spn_high = (uint8_t)(WHEEL_LOADER_DTC_MACHINE_STATE_LOST_SPN >> 16);
        d.dtc1_fmi = (uint8_t)WHEEL_LOADER_DTC_MACHINE_STATE_LOST_FMI;
        d.dtc1_occurrence_count = (uint8_t)(losses < OCCURRENCES_MAX ? losses : OCCURRENCES_MAX);
    }
    wheel_loader_dm1_operator_pack(data, &d, sizeof data);
    send_packed(WHEEL_LOADER_DM1_OPERATOR_FRAME_ID, data, sizeof data,
                wheel_loader_dm1_operator_unused_mask, 0u, NULL);
    if (state_lost != dm1_sent_lost) {
        dm1_changed = 1;
        dm1_change_ms = now_ms;
    }
    dm1_sent_lost = state_lost;
}

void lb_vecu_step(uint32_t elapsed_ms) {
    int fresh, dm1_cycle;
    struct controls c;
    now_ms += elapsed_ms;
    if (state_arrived) { /* a frame before this step is this step's (lock-step: this tick's) */
        state_arrived = 0;
        state_at_ms = now_ms;
    }
    fresh = state_seen && now_ms - state_at_ms <= STATE_TIMEOUT_MS;
    if (fresh) {
        state_lost = 0;
        in_stage_ms += elapsed_ms;
        advance();
    } else if (state_seen && !state_lost) {
        state_lost = 1;
        ++losses;
    }
    c = fresh ? scripted() : waiting();
    if (schedule_due(&controls_due)) send_controls(&c);
    if (schedule_due(&levers_due)) send_levers(&c);
    if (schedule_due(&status_due)) send_status(fresh);
    dm1_cycle = schedule_due(&dm1_due);
    if (dm1_cycle || (state_lost != dm1_sent_lost &&
                      (!dm1_changed || now_ms - dm1_change_ms >= DM1_CHANGE_INTERVAL_MS))) {
        send_dm1();
    }
}
