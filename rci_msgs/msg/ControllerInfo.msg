# One controller plugin the driver can switch to (an entry point of group rci_driver.controllers).

string name                     # the name SwitchController takes
string description              # one line: what it does
bool active                     # true for the controller currently running the loop
string[] parameter_names        # the ROS parameters it declares
