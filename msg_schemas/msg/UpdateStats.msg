# Statistics of one learner update (learner/stats).
std_msgs/Header header           # stamp of the update
uint64 session_id                # the run's session with its sims (0: none, in-process)
uint32 epoch                     # epoch number
string mode                      # update mode chosen this epoch (e.g. reward, cost, both)
float64 conflict_cosine          # cosine between reward and cost gradients
uint64 samples_used              # transitions used for this update
uint64 next_samples              # transitions requested for the next update
bool topped_up                   # whether extra samples were collected this epoch
float64 ep_ret                   # mean episode return
float64 ep_cost                  # mean episode cost
float64 ep_len                   # mean episode length
float64 kl                       # KL divergence between old and new policy
uint64 total_env_steps           # environment steps so far
string[] keys                    # names of further scalars (losses, timings)
float64[] values                 # their values, same length as keys
uint8[] mac                      # HMAC-SHA256 under the run key (empty: unsigned)
