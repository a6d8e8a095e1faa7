# Actions of the learner for one vector step of a group of envs of a sim (learner/command):
# all its envs, or with pipelined lockstep (env groups) the group starting at first_env.
std_msgs/Header header           # stamp of the decision (the learner's clock)
uint64 session_id                # the learner's session with this sim (0: none)
uint64 step_index                # step index this command is for (one per group step, in order)
uint32 first_env                 # index within the sim of the first env commanded (0: all)
uint32 num_envs                  # number of environments commanded (from first_env on)
uint32 act_dim                   # action size of one environment
float64[] actions                # num_envs*act_dim, row-major
uint8[] mac                      # HMAC-SHA256 under the run key (empty: unsigned)
