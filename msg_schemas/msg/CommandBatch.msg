# Actions of the learner for all envs for one vector step (learner/command).
std_msgs/Header header           # stamp of the decision
uint64 step_index                # step index this command is for
uint32 num_envs                  # number of environments
uint32 act_dim                   # action size of one environment
float64[] actions                # num_envs*act_dim, row-major
