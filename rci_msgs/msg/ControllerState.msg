# The state of the driver's active real-time controller plugin (the 1 kHz loop's controller).

string STATUS_RUNNING="running"   # commanding the robot
string STATUS_STOPPED="stopped"   # loaded, not commanding
string STATUS_FAILED="failed"     # stopped by an error; message says why

std_msgs/Header header
string name                       # the controller's name, as listed by ListControllers
string status                     # one of the STATUS_* values
string message                    # human-readable detail (empty when nothing to say)
