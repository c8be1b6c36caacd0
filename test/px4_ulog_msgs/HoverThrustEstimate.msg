uint64 timestamp
uint64 timestamp_sample

float32 hover_thrust
float32 hover_thrust_var

float32 accel_innov
float32 accel_innov_var
float32 accel_innov_test_ratio

float32 accel_noise_var

bool valid
