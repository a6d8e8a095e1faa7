# What a learner's run is (learner/run_info, latched): settings, versions, commit, session.
std_msgs/Header header           # stamp of publication (the learner's clock)
string learner_id                # fully qualified name of the learner node
uint64 session_id                # the run's session with its sims (0: none, in-process)
bool authenticated               # whether the run's commands and answers carry a MAC
string metadata_json             # the espo_run record: a JSON object of string values
uint8[] mac                      # HMAC-SHA256 under the run key (empty: unsigned)
