uint64 timestamp
uint64 timestamp_sample

uint32 device_id
float32 pressure
float32 temperature
uint32 error_count

uint8 ORB_QUEUE_LENGTH = 4
