# Description of the running experiment, published once (reliable, transient local) on
# <namespace>/experiment so that a recording is self-contained.

std_msgs/Header header         # stamp = wall time of publication
string name                    # experiment name from the config
string config_yaml             # the experiment configuration, as loaded and validated (YAML)
string design_yaml             # the computed design: r, b, nu, gain, predicted speed and agreement (YAML)
