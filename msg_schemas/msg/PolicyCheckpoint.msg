# Policy weights and normaliser state in a safe (non-pickle) format (learner/policy).
std_msgs/Header header           # stamp of the checkpoint
uint32 epoch                     # epoch after which it was taken
string format                    # serialisation format of data, e.g. safetensors
uint8[] data                     # the serialised checkpoint
