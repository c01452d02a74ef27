# The controller's digital I/O. Index i is the wire's signal number i (0-based):
# 0 DO0_0 / DI0_0, 1 DO0_1 / DI0_1, 2 DO0_2 / DI0_2, 3 DO0_3 / DI0_3, 4 DO1_0 / DI1_0, 5 DO1_1 / DI1_1
# (the constants of SetDigitalOutput and GetDigitalInput).

std_msgs/Header header
bool[6] digital_inputs          # level of each input, true = high (as last read with GetDIState)
bool[6] digital_outputs         # state of each output, true = on (as last set with SetDO)
string[] input_names            # "DI0_0" ... "DI1_1", index-aligned with digital_inputs
string[] output_names           # "DO0_0" ... "DO1_1", index-aligned with digital_outputs
