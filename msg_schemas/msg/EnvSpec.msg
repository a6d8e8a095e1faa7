# Description of a simulation node's vectorised environment (latched on sim/spec).
std_msgs/Header header           # stamp = sim time of publication
string task                      # task id, e.g. SafetyHopperVelocity-v1
string sim_id                    # unique id of the publishing sim node
uint32 num_envs                  # number of environments stepped per message
uint32 obs_dim                   # observation size of one environment
uint32 act_dim                   # action size of one environment
float64[] action_low             # per-dimension lower action bound (len act_dim)
float64[] action_high            # per-dimension upper action bound (len act_dim)
float64 dt                       # simulated seconds per vector step
uint32 max_episode_steps         # episode length before truncation
float64 cost_limit_hint          # suggested episode cost limit for this task
int64 seed                       # seed of the last reset
uint32 env_index_offset          # global index of this node's first env (multi-sim)
string cost_description          # human-readable definition of the cost signal
string[] objective_names         # a multi-objective task's rewards (StepBatch.reward_vectors
                                 # order); empty for a task with one reward
uint8[] mac                      # HMAC-SHA256 under the run key (empty: unsigned): with a
                                 # key, which sim of a shared namespace is this run's
