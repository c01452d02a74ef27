# Health of the 1 kHz UDP link between the driver's loop and the controller, over the driver's
# statistics window (or since start; see the driver's documentation).

std_msgs/Header header
float64 success_rate            # share of states answered with a command in time, 0..1
float64 response_time_p50       # time from receiving a state to sending its command, s (median)
float64 response_time_p99       # s, 99th percentile
float64 response_time_p999      # s, 99.9th percentile
float64 response_time_max       # s, maximum
uint64 cycles                   # states received
uint64 missed_cycles            # states not answered in time (or gaps in message_id)
uint32 longest_miss_run         # longest run of consecutive missed cycles
uint64 rejected_packets         # datagrams dropped: wrong size, wrong sender or undecodable
bool realtime_scheduling        # the loop runs with a real-time scheduling policy (SCHED_FIFO)
