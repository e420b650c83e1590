/*
 * halfcar_shm.h: the shared-memory wire ABI of halfcar-hil (rt-runner), for a controller
 * (or rig) written in C, C++ or any language with a C FFI.
 *
 * Hand-written; it mirrors rt-runner/src/transport/shm/wire.rs. rt-runner/tests/shm_abi.rs
 * compiles tests/c/layout_check.c against this header and compares every size, alignment,
 * offset, flag bit, name and the fingerprint with the Rust side, so the two cannot drift.
 * docs/shm.md ("The wire ABI") describes the protocol: services, QoS, hello, cycle, stop.
 *
 * The transport is iceoryx2 0.10 publish-subscribe (ipc service type). A peer opens the
 * services with the payload type names below (size and alignment from sizeof/_Alignof);
 * iceoryx2 refuses a peer whose type name, size or alignment differ.
 */
#ifndef HALFCAR_SHM_H
#define HALFCAR_SHM_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- version ----------------------------------------------------------------------- */

/* Every payload's first field. The runner refuses a hello answer with another value and
 * a peer must refuse a runner hello with another value. Bumped together with the ".vN"
 * suffix of the type names on any change of layout, flags or semantics. */
#define HALFCAR_SHM_ABI_VERSION 3u

/* ---- iceoryx2 payload type names --------------------------------------------------- */

#define HALFCAR_SHM_SENSOR_TYPE_NAME "halfcar::SensorFeedbackSample.v3"
#define HALFCAR_SHM_COMMAND_TYPE_NAME "halfcar::ActuatorCommandSample.v3"
#define HALFCAR_SHM_FEEDBACK_TYPE_NAME "halfcar::ActuatorFeedbackSample.v3"

/* ---- service and node names (printf formats; the argument is run.bench_id) ---------- */

/* runner -> controller: halfcar_sensor_feedback_sample; also an event service of the same
 * name (the runner notifies after each sample, a blocking controller waits on it). */
#define HALFCAR_SHM_SERVICE_CONTROLLER_SENSOR "halfcar/%s/controller/sensor"
/* controller -> runner: halfcar_actuator_command_sample (the controller's only publisher:
 * holding it is the single-instance lock of the controller role). */
#define HALFCAR_SHM_SERVICE_CONTROLLER_COMMAND "halfcar/%s/controller/command"
/* runner -> rig: halfcar_actuator_command_sample; also an event service. */
#define HALFCAR_SHM_SERVICE_RIG_COMMAND "halfcar/%s/rig/command"
/* rig -> runner: halfcar_actuator_feedback_sample. */
#define HALFCAR_SHM_SERVICE_RIG_FEEDBACK "halfcar/%s/rig/feedback"
/* The runner's single-instance lock (a uint64_t service nobody sends on). */
#define HALFCAR_SHM_SERVICE_RUNNER_LOCK "halfcar/%s/runner"

/* Node names: the runner's liveness watcher looks the peer up by this name. */
#define HALFCAR_SHM_NODE_RUNNER "halfcar-runner-%s"
#define HALFCAR_SHM_NODE_CONTROLLER "halfcar-controller-%s"
#define HALFCAR_SHM_NODE_RIG "halfcar-rig-%s"

/* ---- QoS of every publish-subscribe service (open with these or with defaults) ------ */

#define HALFCAR_SHM_QOS_MAX_PUBLISHERS 1
#define HALFCAR_SHM_QOS_MAX_SUBSCRIBERS 4
#define HALFCAR_SHM_QOS_MAX_NODES 6
#define HALFCAR_SHM_QOS_HISTORY_SIZE 0
#define HALFCAR_SHM_QOS_SUBSCRIBER_MAX_BUFFER_SIZE 4
#define HALFCAR_SHM_QOS_SUBSCRIBER_MAX_BORROWED_SAMPLES 2
#define HALFCAR_SHM_QOS_SAFE_OVERFLOW 1

/* ---- flag bits (the `flags` field) -------------------------------------------------- */

/* runner -> peer: hello (no cycle data; the answer proves the round trip and carries the
 * peer's ABI version and fingerprint). Peer -> runner: the hello answer. */
#define HALFCAR_SHM_FLAG_HELLO (1u << 0)
/* runner -> peer: the run is over; answer with FLAG_STOP and exit. peer -> runner: ack. */
#define HALFCAR_SHM_FLAG_STOP (1u << 1)
/* sensor sample: body_acc_mps2 holds a measurement (set on every cycle sample). */
#define HALFCAR_SHM_FLAG_BODY_ACC_VALID (1u << 2)
/* rig -> runner: the command violated the rig's own force/slew check. */
#define HALFCAR_SHM_FLAG_ENVELOPE_VIOLATION (1u << 3)
/* rig -> runner: the rig latched its safe state. */
#define HALFCAR_SHM_FLAG_RIG_SAFE_STATE (1u << 4)
/* rig -> runner: the front / rear actuator follows the setpoint. */
#define HALFCAR_SHM_FLAG_RIG_ENABLED_FRONT (1u << 5)
#define HALFCAR_SHM_FLAG_RIG_ENABLED_REAR (1u << 6)
/* rig -> runner: hydraulic supply pressure low. */
#define HALFCAR_SHM_FLAG_PRESSURE_LOW (1u << 7)
/* runner -> rig: the runner is in a fault; latch the safe state. */
#define HALFCAR_SHM_FLAG_RUNNER_FAULT (1u << 8)
/* sensor sample: state, actuator_force_n and measurements hold this cycle's plant state,
 * measured forces and car sensors (set on every cycle sample). */
#define HALFCAR_SHM_FLAG_PLANT_STATE_VALID (1u << 9)

/* ---- sequence numbers --------------------------------------------------------------- */

/* Cycle samples carry the bench cycle (0, 1, 2, ...). Hellos carry HELLO_SEQ_BASE + n, the
 * stop sample STOP_SEQ; an answer echoes the request's seq. */
#define HALFCAR_SHM_HELLO_SEQ_BASE (UINT64_C(1) << 62)
#define HALFCAR_SHM_STOP_SEQ UINT64_MAX

/* ---- payloads ------------------------------------------------------------------------ */
/* Plain data, natural alignment, no implicit padding (the padding there is is a named
 * `reserved` field, written as zero). Every payload starts with the same 32-byte header:
 * abi_version @0, flags @4, seq @8, runner_mono_ns @16, config_fingerprint @24.
 * Times are CLOCK_MONOTONIC in ns. [2] arrays are [front, rear]. */

/* runner -> controller, once per cycle. */
typedef struct halfcar_sensor_feedback_sample {
    uint32_t abi_version;             /* HALFCAR_SHM_ABI_VERSION */
    uint32_t flags;                   /* HALFCAR_SHM_FLAG_* */
    uint64_t seq;                     /* bench cycle, or a hello/stop seq */
    uint64_t runner_mono_ns;          /* when the runner published it (echo it back) */
    uint64_t config_fingerprint;      /* the runner's controller fingerprint */
    double body_corner_velocity_mps[2]; /* absolute body velocity at the mounts, m/s */
    double suspension_velocity_mps[2];  /* relative suspension velocity, m/s */
    double body_acc_mps2;             /* NaN unless HALFCAR_SHM_FLAG_BODY_ACC_VALID */
    double pitch_rate_radps;          /* (v_rear - v_front) / wheelbase, rad/s */
    /* HALFCAR_SHM_FLAG_PLANT_STATE_VALID: what the state-feedback laws need. */
    double state[8];                  /* xc m, pitch rad, x1 m, x2 m, and their rates */
    double actuator_force_n[2];       /* forces applied to the plant this cycle, N */
    double measurements[6];           /* car sensors with their noise: corner body acc
                                         [2] m/s^2, suspension deflection [2] m, wheel
                                         acc [2] m/s^2 */
} halfcar_sensor_feedback_sample;

/* controller -> runner: the answer to the sensor sample with the same seq (also runner ->
 * rig, the command after the safety envelope, with the PID fields zero). */
typedef struct halfcar_actuator_command_sample {
    uint32_t abi_version;             /* HALFCAR_SHM_ABI_VERSION */
    uint32_t flags;                   /* HALFCAR_SHM_FLAG_* (0 in a cycle answer) */
    uint64_t seq;                     /* echo of the request's seq */
    uint64_t runner_mono_ns;          /* echo of the request's runner_mono_ns */
    uint64_t config_fingerprint;      /* the sender's own fingerprint */
    uint64_t peer_rx_mono_ns;         /* when the controller received the request */
    uint64_t peer_tx_mono_ns;         /* when the controller published the answer */
    double force_n[2];                /* force request, N (clipped by the runner) */
    uint8_t enabled[2];               /* 0/1; only meaningful runner -> rig */
    uint8_t reserved[6];              /* explicit padding, zero */
    double error_mps[2];              /* the PID terms, logged by the runner (may be 0) */
    double p_n[2];
    double i_n[2];
    double d_n[2];
    double unsaturated_n[2];          /* p + i + d before saturation */
} halfcar_actuator_command_sample;

/* rig -> runner: the measured force after applying the command with the same seq. */
typedef struct halfcar_actuator_feedback_sample {
    uint32_t abi_version;
    uint32_t flags;
    uint64_t seq;
    uint64_t runner_mono_ns;
    uint64_t config_fingerprint;      /* the rig's fingerprint */
    uint64_t rig_mono_ns;
    double measured_force_n[2];
} halfcar_actuator_feedback_sample;

#if defined(__STDC_VERSION__) && __STDC_VERSION__ >= 201112L
_Static_assert(sizeof(halfcar_sensor_feedback_sample) == 208, "sensor sample: 208 bytes");
_Static_assert(sizeof(halfcar_actuator_command_sample) == 152, "command sample: 152 bytes");
_Static_assert(sizeof(halfcar_actuator_feedback_sample) == 56, "feedback sample: 56 bytes");
_Static_assert(_Alignof(halfcar_sensor_feedback_sample) == 8, "8-byte aligned");
_Static_assert(offsetof(halfcar_actuator_command_sample, error_mps) == 72, "no hidden padding");
#endif

/* ---- the hello handshake ------------------------------------------------------------- */
/* The runner's hello (FLAG_HELLO, seq >= HELLO_SEQ_BASE) carries its fingerprint in
 * config_fingerprint and the fingerprinted values (in the order of the fingerprint
 * functions below) in fields a hello has no other use for:
 *   sensor sample: body_corner_velocity_mps[0..1], suspension_velocity_mps[0..1],
 *                  body_acc_mps2, pitch_rate_radps, state[0..7], actuator_force_n[0..1],
 *                  measurements[0..5], then the bits of runner_mono_ns (as a double):
 *                  the first 23 values (all 9 of the skyhook-PID fingerprint).
 *   command sample (the controller's answer): force_n[0..1], error_mps[0..1], p_n[0..1],
 *                  i_n[0..1], d_n[0..1], unsaturated_n[0..1] (the first 12 values).
 * A controller answers every hello with FLAG_HELLO, the same seq, its own ABI version, its
 * own fingerprint and (optionally) its values, so that the runner can name the first key
 * that differs. On a mismatch it answers first, then refuses. */

/* ---- configuration fingerprint ------------------------------------------------------- */
/* FNV-1a 64 over the little-endian bytes of 64-bit words: a tag, then the IEEE-754 bits of
 * each value. Computed by each side from its own configuration; nobody echoes the other's. */

static inline uint64_t halfcar_shm_fnv1a_word(uint64_t h, uint64_t w) {
    for (int i = 0; i < 8; i++) {
        h ^= (w >> (8 * i)) & 0xffu;
        h *= UINT64_C(0x00000100000001b3);
    }
    return h;
}

static inline uint64_t halfcar_shm_f64_bits(double v) {
    uint64_t b;
    memcpy(&b, &v, sizeof b);
    return b;
}

#define HALFCAR_SHM_FNV_OFFSET UINT64_C(0xcbf29ce484222325)
#define HALFCAR_SHM_MODE_PASSIVE 0
#define HALFCAR_SHM_MODE_ACTIVE 1
#define HALFCAR_SHM_ERROR_RELATIVE 0
#define HALFCAR_SHM_ERROR_ABSOLUTE 1

/* The fingerprint of `n` values with `tag` (1 controller, 2 rig). */
static inline uint64_t halfcar_shm_fingerprint(uint64_t tag, const double *v, size_t n) {
    uint64_t h = halfcar_shm_fnv1a_word(HALFCAR_SHM_FNV_OFFSET, tag);
    for (size_t i = 0; i < n; i++) h = halfcar_shm_fnv1a_word(h, halfcar_shm_f64_bits(v[i]));
    return h;
}

/* The controller fingerprint: [controller] kp, ki, kd, derivative_filter_n,
 * anti_windup_kb, actuator.max_force_n, run.period_us, controller.mode (MODE_*) and
 * controller.error_signal (ERROR_*), in this order, tag 1. This is the whole fingerprint
 * of law = "skyhook_pid" and of a passive run. An active state-feedback law appends, in
 * this order: controller.law (1 lqr, 2 lqg), the designed gain K[front][0..7],
 * K[rear][0..7], K_f[front][0..1], K_f[rear][0..1] (as `rt-runner run` prints them),
 * [controller.lqr] body_acc_wk (0 without the comfort filter), and for the lqg
 * [controller.observer] body_acc_noise_mps2, deflection_noise_m, wheel_acc_noise_mps2,
 * road_noise_m, road_correlation_s, seed: use halfcar_shm_fingerprint(1, values, 31 or
 * 37). */
static inline uint64_t halfcar_shm_controller_fingerprint(double kp, double ki, double kd,
                                                          double derivative_filter_n,
                                                          double anti_windup_kb,
                                                          double max_force_n, double period_us,
                                                          int mode, int error_signal) {
    const double v[9] = {kp, ki, kd, derivative_filter_n, anti_windup_kb,
                         max_force_n, period_us, (double)mode, (double)error_signal};
    return halfcar_shm_fingerprint(1, v, 9);
}

/* The rig fingerprint: actuator.max_slew_n_per_s, actuator.max_force_n, run.period_us,
 * actuator.bandwidth_hz, tag 2. */
static inline uint64_t halfcar_shm_rig_fingerprint(double max_slew_n_per_s, double max_force_n,
                                                   double period_us, double bandwidth_hz) {
    const double v[4] = {max_slew_n_per_s, max_force_n, period_us, bandwidth_hz};
    return halfcar_shm_fingerprint(2, v, 4);
}

#ifdef __cplusplus
}
#endif

#endif /* HALFCAR_SHM_H */
