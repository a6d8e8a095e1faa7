# Actions of the learner for all envs for one vector step (learner/command).
std_msgs/Header header           # stamp of the decision (the learner's clock)
uint64 session_id                # the learner's session with this sim (0: none)
uint64 step_index                # step index this command is for
uint32 num_envs                  # number of environments
uint32 act_dim                   # action size of one environment
float64[] actions                # num_envs*act_dim, row-major
uint8[] mac                      # HMAC-SHA256 under the run key (empty: unsigned)
