# One method's estimate of the number of objects in the hand.
builtin_interfaces/Time stamp
uint64 trial_id
# The hand state it estimates.
uint64 hand_seq
string method
# The model, name@version.
string model
# P(0), P(1), P(2), P(3), P(>=4)
float64[5] probs
uint32 count
float64 expected
# The grasp-volume upper bound, where the method has one.
bool has_volume_bound
float64 volume_bound
uint64 latency_ns
bool valid
# The estimate at the closed phase that the lift is decided on.
bool decision
