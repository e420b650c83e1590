/* Prints the ABI that include/halfcar_shm.h declares, one fact a line, for
 * rt-runner/tests/shm_abi.rs to compare with the Rust side (wire.rs):
 *   struct NAME SIZE ALIGN          field NAME FIELD OFFSET SIZE
 *   const NAME VALUE                name NAME STRING
 *   fingerprint controller|rig HEX  (of the paper configuration)
 * Build: cc -std=c11 -Wall -Wextra -Werror -Iinclude tests/c/layout_check.c */
#include <stdalign.h>
#include <stdio.h>

#include "halfcar_shm.h"

#define STRUCT(T) printf("struct %s %zu %zu\n", #T, sizeof(T), alignof(T))
#define FIELD(T, F) printf("field %s %s %zu %zu\n", #T, #F, offsetof(T, F), sizeof(((T *)0)->F))
#define CONST(C) printf("const %s %llu\n", #C, (unsigned long long)(C))
#define NAME(N, ...)                          \
    do {                                      \
        char b[256];                          \
        snprintf(b, sizeof b, N, __VA_ARGS__); \
        printf("name %s %s\n", #N, b);        \
    } while (0)

int main(void) {
    STRUCT(halfcar_sensor_feedback_sample);
    FIELD(halfcar_sensor_feedback_sample, abi_version);
    FIELD(halfcar_sensor_feedback_sample, flags);
    FIELD(halfcar_sensor_feedback_sample, seq);
    FIELD(halfcar_sensor_feedback_sample, runner_mono_ns);
    FIELD(halfcar_sensor_feedback_sample, config_fingerprint);
    FIELD(halfcar_sensor_feedback_sample, body_corner_velocity_mps);
    FIELD(halfcar_sensor_feedback_sample, suspension_velocity_mps);
    FIELD(halfcar_sensor_feedback_sample, body_acc_mps2);
    FIELD(halfcar_sensor_feedback_sample, pitch_rate_radps);
    FIELD(halfcar_sensor_feedback_sample, state);
    FIELD(halfcar_sensor_feedback_sample, actuator_force_n);
    FIELD(halfcar_sensor_feedback_sample, measurements);

    STRUCT(halfcar_actuator_command_sample);
    FIELD(halfcar_actuator_command_sample, abi_version);
    FIELD(halfcar_actuator_command_sample, flags);
    FIELD(halfcar_actuator_command_sample, seq);
    FIELD(halfcar_actuator_command_sample, runner_mono_ns);
    FIELD(halfcar_actuator_command_sample, config_fingerprint);
    FIELD(halfcar_actuator_command_sample, peer_rx_mono_ns);
    FIELD(halfcar_actuator_command_sample, peer_tx_mono_ns);
    FIELD(halfcar_actuator_command_sample, force_n);
    FIELD(halfcar_actuator_command_sample, enabled);
    FIELD(halfcar_actuator_command_sample, reserved);
    FIELD(halfcar_actuator_command_sample, error_mps);
    FIELD(halfcar_actuator_command_sample, p_n);
    FIELD(halfcar_actuator_command_sample, i_n);
    FIELD(halfcar_actuator_command_sample, d_n);
    FIELD(halfcar_actuator_command_sample, unsaturated_n);

    STRUCT(halfcar_actuator_feedback_sample);
    FIELD(halfcar_actuator_feedback_sample, abi_version);
    FIELD(halfcar_actuator_feedback_sample, flags);
    FIELD(halfcar_actuator_feedback_sample, seq);
    FIELD(halfcar_actuator_feedback_sample, runner_mono_ns);
    FIELD(halfcar_actuator_feedback_sample, config_fingerprint);
    FIELD(halfcar_actuator_feedback_sample, rig_mono_ns);
    FIELD(halfcar_actuator_feedback_sample, measured_force_n);

    CONST(HALFCAR_SHM_ABI_VERSION);
    CONST(HALFCAR_SHM_FLAG_HELLO);
    CONST(HALFCAR_SHM_FLAG_STOP);
    CONST(HALFCAR_SHM_FLAG_BODY_ACC_VALID);
    CONST(HALFCAR_SHM_FLAG_ENVELOPE_VIOLATION);
    CONST(HALFCAR_SHM_FLAG_RIG_SAFE_STATE);
    CONST(HALFCAR_SHM_FLAG_RIG_ENABLED_FRONT);
    CONST(HALFCAR_SHM_FLAG_RIG_ENABLED_REAR);
    CONST(HALFCAR_SHM_FLAG_PRESSURE_LOW);
    CONST(HALFCAR_SHM_FLAG_RUNNER_FAULT);
    CONST(HALFCAR_SHM_FLAG_PLANT_STATE_VALID);
    CONST(HALFCAR_SHM_HELLO_SEQ_BASE);
    CONST(HALFCAR_SHM_STOP_SEQ);
    CONST(HALFCAR_SHM_QOS_MAX_PUBLISHERS);
    CONST(HALFCAR_SHM_QOS_MAX_SUBSCRIBERS);
    CONST(HALFCAR_SHM_QOS_MAX_NODES);
    CONST(HALFCAR_SHM_QOS_HISTORY_SIZE);
    CONST(HALFCAR_SHM_QOS_SUBSCRIBER_MAX_BUFFER_SIZE);
    CONST(HALFCAR_SHM_QOS_SUBSCRIBER_MAX_BORROWED_SAMPLES);
    CONST(HALFCAR_SHM_QOS_SAFE_OVERFLOW);

    printf("name HALFCAR_SHM_SENSOR_TYPE_NAME %s\n", HALFCAR_SHM_SENSOR_TYPE_NAME);
    printf("name HALFCAR_SHM_COMMAND_TYPE_NAME %s\n", HALFCAR_SHM_COMMAND_TYPE_NAME);
    printf("name HALFCAR_SHM_FEEDBACK_TYPE_NAME %s\n", HALFCAR_SHM_FEEDBACK_TYPE_NAME);
    NAME(HALFCAR_SHM_SERVICE_CONTROLLER_SENSOR, "shm0");
    NAME(HALFCAR_SHM_SERVICE_CONTROLLER_COMMAND, "shm0");
    NAME(HALFCAR_SHM_SERVICE_RIG_COMMAND, "shm0");
    NAME(HALFCAR_SHM_SERVICE_RIG_FEEDBACK, "shm0");
    NAME(HALFCAR_SHM_SERVICE_RUNNER_LOCK, "shm0");
    NAME(HALFCAR_SHM_NODE_RUNNER, "shm0");
    NAME(HALFCAR_SHM_NODE_CONTROLLER, "shm0");
    NAME(HALFCAR_SHM_NODE_RIG, "shm0");

    /* The paper configuration (bench-configs/pothole-40kmh.toml). */
    printf("fingerprint controller %016llx\n",
           (unsigned long long)halfcar_shm_controller_fingerprint(
               1200.0, 450.0, 500.0, 20.0, 1.0, 5000.0, 1000.0, HALFCAR_SHM_MODE_ACTIVE,
               HALFCAR_SHM_ERROR_RELATIVE));
    printf("fingerprint rig %016llx\n",
           (unsigned long long)halfcar_shm_rig_fingerprint(200000.0, 5000.0, 1000.0, 50.0));
    return 0;
}
