# A trial's phase change, with its ground truth.
builtin_interfaces/Time stamp
uint64 trial_id
# start, approach, closed, lift, settled, end, label
string phase
# ball, cube, foam-cube
string object_kind
uint32 pile_count
# Objects that stayed in the hand: set on end and label.
bool labelled
uint32 label
# Who gave the label: sim, operator or weighed
string source
# The pre-grasp: spread and F1..F3 inner-link targets (rad), wrist pose (m, rotation vector in rad).
float64 spread
float64[3] fingers
float64[6] wrist_pose
