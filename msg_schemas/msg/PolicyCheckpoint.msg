# Policy weights and normaliser state in a safe (non-pickle) format (learner/policy).
std_msgs/Header header           # stamp of the checkpoint
uint64 session_id                # the run's session with its sims (0: none, in-process)
uint32 epoch                     # epoch after which it was taken
string format                    # serialisation format of data, e.g. safetensors
uint8[] data                     # the serialised checkpoint
uint8[] mac                      # HMAC-SHA256 under the run key (empty: unsigned)
