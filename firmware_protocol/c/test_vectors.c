/**
 * @file test_vectors.c
 *
 * @brief Checks the generated C code and the crawler_e2e helpers against the shared test vectors.
 *
 * tests/test_protocol_c.py compiles this with gcc -std=c99 -Wall -Wextra -Werror and runs it on a
 * text file it writes from firmware_protocol/vectors.json, one vector per line:
 *
 *   F <message> <counter|-> <hex> <Signal>=<value>~<tolerance> ...   a valid frame
 *   I <id hex> <hex|-> <reason>                                      an invalid frame
 *   E <message> <counter|-> <bad signal> <Signal>=<value> ...        values that must not encode
 *
 * For F it packs the values with the range-checked helpers and compares the bytes, unpacks the hex
 * and compares the values within tolerance, and checks the CRC; for I it checks that the frame is
 * refused for its reason; for E that packing reports the named signal. Prints one line per failure
 * and a summary line "vectors: frames=N invalid=N encode_errors=N builtin=N failures=N".
 */

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "crawler_e2e.h"

#define MAX_SIGNALS (5)
#define MAX_LINE (1024)
#define MAX_DLC (8)
#define NO_COUNTER (-1)

static int failures = 0;

static void fail(int line, const char *what)
{
    printf("FAIL line %d: %s\n", line, what);
    failures++;
}

/* One message of the contract seen through uniform adapters: values in DBC signal order. */
struct message_case {
    const char *name;
    uint16_t frame_id;
    size_t length;
    bool has_counter;
    bool has_crc;
    size_t signal_count;
    const char *signals[MAX_SIGNALS];
    int (*pack)(uint8_t *dst_p, const double *values, uint8_t counter, const char **bad_signal_pp);
    /* Returns 0, -EINVAL (length) or CRAWLER_E2E_ERANGE (a raw value outside its range). */
    int (*unpack)(const uint8_t *src_p, size_t size, double *values, uint8_t *counter_p);
};

static int pack_motor_command(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    return crawler_e2e_pack_motor_command(d, MAX_DLC, v[0], v[1], (uint8_t)v[2], c, b);
}

static int unpack_motor_command(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_motor_command_t m;

    if ((n != CRAWLER_MOTOR_COMMAND_LENGTH) || (crawler_motor_command_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_motor_command_left_speed_decode(m.left_speed);
    v[1] = crawler_motor_command_right_speed_decode(m.right_speed);
    v[2] = crawler_motor_command_mode_decode(m.mode);
    *c = m.counter;
    return (crawler_motor_command_left_speed_is_in_range(m.left_speed)
            && crawler_motor_command_right_speed_is_in_range(m.right_speed)
            && crawler_motor_command_mode_is_in_range(m.mode)) ? 0 : CRAWLER_E2E_ERANGE;
}

static int pack_bridge_heartbeat(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    return crawler_e2e_pack_bridge_heartbeat(d, MAX_DLC, (uint8_t)v[0], (uint8_t)v[1], c, b);
}

static int unpack_bridge_heartbeat(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_bridge_heartbeat_t m;

    if ((n != CRAWLER_BRIDGE_HEARTBEAT_LENGTH) || (crawler_bridge_heartbeat_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_bridge_heartbeat_state_decode(m.state);
    v[1] = crawler_bridge_heartbeat_protocol_version_decode(m.protocol_version);
    *c = m.counter;
    return crawler_bridge_heartbeat_state_is_in_range(m.state) ? 0 : CRAWLER_E2E_ERANGE;
}

static int pack_track_speeds(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    return crawler_e2e_pack_track_speeds(d, MAX_DLC, v[0], v[1], c, b);
}

static int unpack_track_speeds(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_track_speeds_t m;

    if ((n != CRAWLER_TRACK_SPEEDS_LENGTH) || (crawler_track_speeds_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_track_speeds_left_speed_decode(m.left_speed);
    v[1] = crawler_track_speeds_right_speed_decode(m.right_speed);
    *c = m.counter;
    return 0; /* both speeds use their whole raw range */
}

static int pack_track_positions(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    (void)c;
    return crawler_e2e_pack_track_positions(d, MAX_DLC, (int32_t)v[0], (int32_t)v[1], b);
}

static int unpack_track_positions(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_track_positions_t m;

    (void)c;
    if ((n != CRAWLER_TRACK_POSITIONS_LENGTH) || (crawler_track_positions_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_track_positions_left_ticks_decode(m.left_ticks);
    v[1] = crawler_track_positions_right_ticks_decode(m.right_ticks);
    return 0;
}

static int pack_imu_gyro(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    return crawler_e2e_pack_imu_gyro(d, MAX_DLC, v[0], v[1], v[2], c, b);
}

static int unpack_imu_gyro(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_imu_gyro_t m;

    if ((n != CRAWLER_IMU_GYRO_LENGTH) || (crawler_imu_gyro_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_imu_gyro_rate_x_decode(m.rate_x);
    v[1] = crawler_imu_gyro_rate_y_decode(m.rate_y);
    v[2] = crawler_imu_gyro_rate_z_decode(m.rate_z);
    *c = m.counter;
    return 0;
}

static int pack_imu_accel(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    return crawler_e2e_pack_imu_accel(d, MAX_DLC, v[0], v[1], v[2], c, b);
}

static int unpack_imu_accel(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_imu_accel_t m;

    if ((n != CRAWLER_IMU_ACCEL_LENGTH) || (crawler_imu_accel_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_imu_accel_accel_x_decode(m.accel_x);
    v[1] = crawler_imu_accel_accel_y_decode(m.accel_y);
    v[2] = crawler_imu_accel_accel_z_decode(m.accel_z);
    *c = m.counter;
    return 0;
}

static int pack_odom_velocity(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    return crawler_e2e_pack_odom_velocity(d, MAX_DLC, v[0], v[1], v[2], c, b);
}

static int unpack_odom_velocity(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_odom_velocity_t m;

    if ((n != CRAWLER_ODOM_VELOCITY_LENGTH) || (crawler_odom_velocity_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_odom_velocity_vx_decode(m.vx);
    v[1] = crawler_odom_velocity_vy_decode(m.vy);
    v[2] = crawler_odom_velocity_quality_decode(m.quality);
    *c = m.counter;
    return crawler_odom_velocity_quality_is_in_range(m.quality) ? 0 : CRAWLER_E2E_ERANGE;
}

static int pack_odom_pose(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    (void)c;
    return crawler_e2e_pack_odom_pose(d, MAX_DLC, v[0], v[1], v[2], b);
}

static int unpack_odom_pose(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_odom_pose_t m;

    (void)c;
    if ((n != CRAWLER_ODOM_POSE_LENGTH) || (crawler_odom_pose_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_odom_pose_x_decode(m.x);
    v[1] = crawler_odom_pose_y_decode(m.y);
    v[2] = crawler_odom_pose_theta_decode(m.theta);
    return (crawler_odom_pose_x_is_in_range(m.x) && crawler_odom_pose_y_is_in_range(m.y)
            && crawler_odom_pose_theta_is_in_range(m.theta)) ? 0 : CRAWLER_E2E_ERANGE;
}

static int pack_crawler_status(uint8_t *d, const double *v, uint8_t c, const char **b)
{
    return crawler_e2e_pack_crawler_status(d, MAX_DLC, (uint8_t)v[0], (uint8_t)v[1], v[2], (uint16_t)v[3],
                                           (uint8_t)v[4], c, b);
}

static int unpack_crawler_status(const uint8_t *s, size_t n, double *v, uint8_t *c)
{
    struct crawler_crawler_status_t m;

    if ((n != CRAWLER_CRAWLER_STATUS_LENGTH) || (crawler_crawler_status_unpack(&m, s, n) != 0)) {
        return -EINVAL;
    }
    v[0] = crawler_crawler_status_state_decode(m.state);
    v[1] = crawler_crawler_status_faults_decode(m.faults);
    v[2] = crawler_crawler_status_battery_voltage_decode(m.battery_voltage);
    v[3] = crawler_crawler_status_rejected_commands_decode(m.rejected_commands);
    v[4] = crawler_crawler_status_protocol_version_decode(m.protocol_version);
    *c = m.counter;
    return crawler_crawler_status_state_is_in_range(m.state) ? 0 : CRAWLER_E2E_ERANGE;
}

static const struct message_case cases[] = {
    {"MotorCommand", CRAWLER_MOTOR_COMMAND_FRAME_ID, CRAWLER_MOTOR_COMMAND_LENGTH, true, true, 3,
     {"LeftSpeed", "RightSpeed", "Mode"}, pack_motor_command, unpack_motor_command},
    {"BridgeHeartbeat", CRAWLER_BRIDGE_HEARTBEAT_FRAME_ID, CRAWLER_BRIDGE_HEARTBEAT_LENGTH, true, false, 2,
     {"State", "ProtocolVersion"}, pack_bridge_heartbeat, unpack_bridge_heartbeat},
    {"TrackSpeeds", CRAWLER_TRACK_SPEEDS_FRAME_ID, CRAWLER_TRACK_SPEEDS_LENGTH, true, true, 2,
     {"LeftSpeed", "RightSpeed"}, pack_track_speeds, unpack_track_speeds},
    {"TrackPositions", CRAWLER_TRACK_POSITIONS_FRAME_ID, CRAWLER_TRACK_POSITIONS_LENGTH, false, false, 2,
     {"LeftTicks", "RightTicks"}, pack_track_positions, unpack_track_positions},
    {"ImuGyro", CRAWLER_IMU_GYRO_FRAME_ID, CRAWLER_IMU_GYRO_LENGTH, true, false, 3,
     {"RateX", "RateY", "RateZ"}, pack_imu_gyro, unpack_imu_gyro},
    {"ImuAccel", CRAWLER_IMU_ACCEL_FRAME_ID, CRAWLER_IMU_ACCEL_LENGTH, true, false, 3,
     {"AccelX", "AccelY", "AccelZ"}, pack_imu_accel, unpack_imu_accel},
    {"OdomVelocity", CRAWLER_ODOM_VELOCITY_FRAME_ID, CRAWLER_ODOM_VELOCITY_LENGTH, true, false, 3,
     {"Vx", "Vy", "Quality"}, pack_odom_velocity, unpack_odom_velocity},
    {"OdomPose", CRAWLER_ODOM_POSE_FRAME_ID, CRAWLER_ODOM_POSE_LENGTH, false, false, 3,
     {"X", "Y", "Theta"}, pack_odom_pose, unpack_odom_pose},
    {"CrawlerStatus", CRAWLER_CRAWLER_STATUS_FRAME_ID, CRAWLER_CRAWLER_STATUS_LENGTH, true, true, 5,
     {"State", "Faults", "BatteryVoltage", "RejectedCommands", "ProtocolVersion"},
     pack_crawler_status, unpack_crawler_status},
};

#define CASE_COUNT (sizeof(cases) / sizeof(cases[0]))

static const struct message_case *case_by_name(const char *name)
{
    size_t i;

    for (i = 0u; i < CASE_COUNT; i++) {
        if (strcmp(cases[i].name, name) == 0) {
            return &cases[i];
        }
    }
    return NULL;
}

static const struct message_case *case_by_id(unsigned long frame_id)
{
    size_t i;

    for (i = 0u; i < CASE_COUNT; i++) {
        if (cases[i].frame_id == frame_id) {
            return &cases[i];
        }
    }
    return NULL;
}

/* Parse "-" (empty) or an even number of hex digits; returns the byte count or -1. */
static int parse_hex(const char *text, uint8_t *bytes_p, size_t capacity)
{
    size_t count = 0u;
    unsigned int byte;

    if (strcmp(text, "-") == 0) {
        return 0;
    }
    while ((text[0] != '\0') && (text[1] != '\0') && (count < capacity)) {
        if (sscanf(text, "%2x", &byte) != 1) {
            return -1;
        }
        bytes_p[count++] = (uint8_t)byte;
        text += 2;
    }
    return (text[0] == '\0') ? (int)count : -1;
}

/* Parse "<Signal>=<value>[~<tolerance>]" tokens into the case's signal order. */
static bool parse_values(const struct message_case *mc, char *tokens_p, double *values, double *tolerances)
{
    size_t seen = 0u;
    size_t i;
    char *token;

    for (token = strtok(tokens_p, " \n"); token != NULL; token = strtok(NULL, " \n")) {
        char *equals = strchr(token, '=');
        char *tilde = strchr(token, '~');

        if (equals == NULL) {
            return false;
        }
        *equals = '\0';
        for (i = 0u; (i < mc->signal_count) && (strcmp(mc->signals[i], token) != 0); i++) {
        }
        if (i == mc->signal_count) {
            return false;
        }
        values[i] = strtod(equals + 1, NULL);
        tolerances[i] = (tilde != NULL) ? strtod(tilde + 1, NULL) : 0.0;
        seen++;
    }
    return seen == mc->signal_count;
}

static int parse_counter(const char *text)
{
    return (strcmp(text, "-") == 0) ? NO_COUNTER : atoi(text);
}

static void check_frame(int line, char *rest_p)
{
    char name[64], counter_text[8], hex[2 * MAX_DLC + 2];
    int offset = 0;
    const struct message_case *mc;
    double values[MAX_SIGNALS], tolerances[MAX_SIGNALS], decoded[MAX_SIGNALS];
    uint8_t expected[MAX_DLC], packed[MAX_DLC];
    uint8_t counter = 0u;
    int length, counter_value;
    size_t i;

    if ((sscanf(rest_p, "%63s %7s %17s %n", name, counter_text, hex, &offset) != 3)
        || ((mc = case_by_name(name)) == NULL) || !parse_values(mc, rest_p + offset, values, tolerances)) {
        fail(line, "cannot parse the frame vector");
        return;
    }
    length = parse_hex(hex, expected, MAX_DLC);
    counter_value = parse_counter(counter_text);
    if ((length != (int)mc->length) || ((counter_value != NO_COUNTER) != mc->has_counter)) {
        fail(line, "vector length or counter does not fit the message");
        return;
    }
    /* encode: physical values -> the vector's bytes */
    if ((mc->pack(packed, values, (uint8_t)(mc->has_counter ? counter_value : 0), NULL) != length)
        || (memcmp(packed, expected, (size_t)length) != 0)) {
        fail(line, "packing the physical values does not give the vector's bytes");
    }
    /* decode: the vector's bytes -> physical values within tolerance */
    if (mc->unpack(expected, (size_t)length, decoded, &counter) != 0) {
        fail(line, "unpacking the vector's bytes fails or reports a value out of range");
        return;
    }
    for (i = 0u; i < mc->signal_count; i++) {
        if (!(fabs(decoded[i] - values[i]) <= tolerances[i])) {
            printf("  %s: decoded %.9g, expected %.9g +- %.3g\n", mc->signals[i], decoded[i], values[i],
                   tolerances[i]);
            fail(line, "a decoded value is off");
        }
    }
    if (mc->has_counter && (counter != (uint8_t)counter_value)) {
        fail(line, "the decoded counter is off");
    }
    if (mc->has_crc && !crawler_e2e_crc_ok(mc->frame_id, expected, (size_t)length)) {
        fail(line, "the CRC check refuses a valid frame");
    }
    if (mc->frame_id == CRAWLER_MOTOR_COMMAND_FRAME_ID) {
        struct crawler_e2e_command_rx rx;
        struct crawler_e2e_motor_command command;

        crawler_e2e_command_rx_init(&rx);
        if ((crawler_e2e_receive_motor_command(&rx, expected, (size_t)length, &command)
             != CRAWLER_E2E_RX_ACCEPTED)
            || !(fabs(command.left_speed - values[0]) <= tolerances[0]) || (command.mode != (uint8_t)values[2])) {
            fail(line, "the MotorCommand receiver does not accept a valid first frame");
        }
        if ((crawler_e2e_receive_motor_command(&rx, expected, (size_t)length, &command)
             != CRAWLER_E2E_RX_REPEATED_COUNTER) || (rx.rejected_commands != 1u)) {
            fail(line, "the MotorCommand receiver accepts a repeated counter or does not count it");
        }
    }
}

static void check_invalid(int line, const char *rest_p)
{
    char hex[64], reason[32];
    unsigned long frame_id;
    uint8_t data[MAX_DLC + 1];
    double decoded[MAX_SIGNALS];
    uint8_t counter;
    const struct message_case *mc;
    int length;

    if (sscanf(rest_p, "%lx %63s %31s", &frame_id, hex, reason) != 3
        || (length = parse_hex(hex, data, sizeof(data))) < 0) {
        fail(line, "cannot parse the invalid-frame vector");
        return;
    }
    mc = case_by_id(frame_id);
    if (strcmp(reason, "unknown_id") == 0) {
        if (mc != NULL) {
            fail(line, "an unknown ID is in the contract");
        }
        return;
    }
    if (mc == NULL) {
        fail(line, "the vector's ID is not in the contract");
        return;
    }
    if (strcmp(reason, "bad_length") == 0) {
        if ((length == (int)mc->length) || (mc->unpack(data, (size_t)length, decoded, &counter) != -EINVAL)) {
            fail(line, "a frame of the wrong length is not refused");
        }
    } else if (strcmp(reason, "crc") == 0) {
        if (!mc->has_crc || (length != (int)mc->length)
            || crawler_e2e_crc_ok(mc->frame_id, data, (size_t)length)) {
            fail(line, "a frame with a bad CRC passes the CRC check");
        }
    } else if (strcmp(reason, "range") == 0) {
        if ((mc->has_crc && !crawler_e2e_crc_ok(mc->frame_id, data, (size_t)length))
            || (mc->unpack(data, (size_t)length, decoded, &counter) != CRAWLER_E2E_ERANGE)) {
            fail(line, "an out-of-range value is not reported");
        }
    } else {
        fail(line, "unknown reason");
        return;
    }
    if (mc->frame_id == CRAWLER_MOTOR_COMMAND_FRAME_ID) {
        static const char *const expected[] = {"accepted", "bad_length", "crc", "range", "repeated"};
        struct crawler_e2e_command_rx rx;
        struct crawler_e2e_motor_command command;
        enum crawler_e2e_rx_status status;

        crawler_e2e_command_rx_init(&rx);
        status = crawler_e2e_receive_motor_command(&rx, data, (size_t)length, &command);
        if ((strcmp(expected[status], reason) != 0) || (rx.rejected_commands != 1u)) {
            fail(line, "the MotorCommand receiver does not refuse and count the frame for its reason");
        }
    }
}

static void check_encode_error(int line, char *rest_p)
{
    char name[64], counter_text[8], signal[64];
    int offset = 0;
    const struct message_case *mc;
    double values[MAX_SIGNALS], tolerances[MAX_SIGNALS];
    uint8_t packed[MAX_DLC];
    const char *bad_signal = NULL;
    int counter_value;

    if ((sscanf(rest_p, "%63s %7s %63s %n", name, counter_text, signal, &offset) != 3)
        || ((mc = case_by_name(name)) == NULL) || !parse_values(mc, rest_p + offset, values, tolerances)) {
        fail(line, "cannot parse the encode-error vector");
        return;
    }
    counter_value = parse_counter(counter_text);
    if ((mc->pack(packed, values, (uint8_t)((counter_value == NO_COUNTER) ? 0 : counter_value), &bad_signal)
         != CRAWLER_E2E_ERANGE) || (bad_signal == NULL) || (strcmp(bad_signal, signal) != 0)) {
        printf("  expected %s to be reported, got %s\n", signal, (bad_signal == NULL) ? "nothing" : bad_signal);
        fail(line, "packing does not report the out-of-range signal");
    }
}

/* Facts that need no vector file. */
static int check_builtin(void)
{
    static const uint8_t check_input[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
    struct crawler_e2e_counter_check check;
    uint8_t frame[MAX_DLC];
    const char *bad_signal = NULL;
    int checks = 0;

    checks++;
    if (crawler_e2e_crc8(check_input, sizeof(check_input)) != 0x4Bu) {
        fail(0, "CRC-8/SAE-J1850 check value over \"123456789\" is not 0x4B");
    }
    checks++;
    if ((crawler_e2e_pack_motor_command(frame, sizeof(frame), NAN, 0.0, 1u, 0u, &bad_signal)
         != CRAWLER_E2E_ERANGE) || (strcmp(bad_signal, "LeftSpeed") != 0)) {
        fail(0, "a NaN speed is not reported");
    }
    checks++;
    if (crawler_e2e_pack_imu_accel(frame, sizeof(frame), 0.0, 0.0, INFINITY, 0u, &bad_signal)
        != CRAWLER_E2E_ERANGE) {
        fail(0, "an infinite acceleration is not reported");
    }
    checks++;
    if (crawler_e2e_pack_motor_command(frame, 5u, 0.0, 0.0, 1u, 0u, NULL) != -EINVAL) {
        fail(0, "a too small buffer is not refused");
    }
    checks++;
    if ((crawler_e2e_counter_next(14u) != 15u) || (crawler_e2e_counter_next(15u) != 0u)) {
        fail(0, "the counter does not wrap modulo 16");
    }
    checks++;
    crawler_e2e_counter_check_init(&check);
    if ((crawler_e2e_counter_check(&check, 15u) != CRAWLER_E2E_COUNTER_OK)
        || (crawler_e2e_counter_check(&check, 0u) != CRAWLER_E2E_COUNTER_OK)
        || (crawler_e2e_counter_check(&check, 0u) != CRAWLER_E2E_COUNTER_REPEATED)
        || (crawler_e2e_counter_check(&check, 2u) != CRAWLER_E2E_COUNTER_SKIPPED)
        || (crawler_e2e_counter_check(&check, 3u) != CRAWLER_E2E_COUNTER_OK)) {
        fail(0, "the counter check misclassifies OK / REPEATED / SKIPPED");
    }
    return checks;
}

int main(int argc, char **argv)
{
    char text[MAX_LINE];
    FILE *file;
    int line = 0, frames = 0, invalid = 0, encode_errors = 0, builtin;

    if (argc != 2) {
        fprintf(stderr, "usage: %s VECTORS.txt\n", argv[0]);
        return 2;
    }
    file = fopen(argv[1], "r");
    if (file == NULL) {
        perror(argv[1]);
        return 2;
    }
    builtin = check_builtin();
    while (fgets(text, sizeof(text), file) != NULL) {
        line++;
        if ((text[0] == '\n') || (text[0] == '#')) {
            continue;
        }
        if ((text[0] == 'F') && (text[1] == ' ')) {
            check_frame(line, text + 2);
            frames++;
        } else if ((text[0] == 'I') && (text[1] == ' ')) {
            check_invalid(line, text + 2);
            invalid++;
        } else if ((text[0] == 'E') && (text[1] == ' ')) {
            check_encode_error(line, text + 2);
            encode_errors++;
        } else {
            fail(line, "unknown vector kind");
        }
    }
    fclose(file);
    printf("vectors: frames=%d invalid=%d encode_errors=%d builtin=%d failures=%d\n", frames, invalid,
           encode_errors, builtin, failures);
    return (failures == 0) ? 0 : 1;
}
