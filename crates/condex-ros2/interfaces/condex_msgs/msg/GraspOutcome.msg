# One executed grasp's result, as condex's arm-control reports it after the lift: the trial
# that becomes the object's next ConDex context.
#
# header.stamp: when the outcome was judged; header.frame_id: the robot base frame.
std_msgs/Header header
# The planner's grasp id, the object it belongs to, and the attempt on that object (from 1).
uint64 grasp_id
uint64 object_id
uint32 attempt
# Whether the object stayed in the hand through the lift.
bool success
# Finger opening (m) and squeezing force (N) after the lift.
float64 width_m
float64 force_n
# The executed grasp: the TCP pose at the grasp, in the robot base frame.
geometry_msgs/Pose grasp_in_base
