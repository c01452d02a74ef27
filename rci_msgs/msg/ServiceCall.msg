# One service call the driver answered, as the recorder stores it (topic /rci/service_calls).

std_msgs/Header header          # stamp: when the call was answered
string service                  # the service's name, e.g. /rci/set_joint_impedance
string service_type             # e.g. rci_msgs/srv/SetJointImpedance (empty when not known)
string request_yaml             # the request's fields as one-line YAML
string response_yaml            # the response's fields as one-line YAML
bool success                    # the response's `success` field when it has one, else true
