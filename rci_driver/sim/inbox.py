"""Which received command runs in a cycle, and the time it carries (the command policy).

Policy "arrival" (the default): a command's time is when it arrives, not its message_id. Each
cycle the newest command that arrived since the last cycle runs, whatever id it carries: a
client that finds no new state within 1 ms sends its next sample with the same message_id again
(a resend, not a duplicate), and commands that arrive together are a late client's successive
samples. The id only says which state a command answers. At a motion's start the vendor client
first answers the 90-230 states queued in its socket during StartMove's one-second wait, in a
burst of a few ms; so until one command has run, only an answer to the newest state sent counts.

Policy "first-per-id" (the earlier rule): only an answer to the newest state, or the one before
it, runs, and each id runs once.

Decoding is double buffered: a datagram is decoded into a spare record that is swapped in when it
is the better candidate, so the 1 kHz path copies no record.
"""

from __future__ import annotations

from rci_driver import protocol as wire


class CommandInbox:
    def __init__(self, arrival: bool, counters: dict[str, int]) -> None:
        self.arrival = arrival
        self.counters = counters
        self.last_sent_id = -1  # the newest state gone out: commands may answer it
        self.last_executed_id = -1
        self.open = False  # a motion runs: commands are candidates
        self.executed = 0  # commands run in this motion
        self._stamp = 0  # the time of the command being run, in the client's samples (see take)
        # arrival: the client's samples that came for this cycle (candidates, superseded ones
        # included) and for the next (the carry), not yet run
        self._samples = 0
        self._carry_samples = 0
        # the commands decoded for this cycle, whatever became of them, and for the next (the
        # carry): a missed cycle with none is one the client sent nothing for
        self.arrived = 0
        self._carry_arrived = 0
        # this cycle's candidate (decode into _incoming, swap when better)
        self._incoming = wire.new_command()
        self.candidate = wire.new_command()
        self.candidate_id = -1
        self.has_candidate = False
        # arrival: a command that arrived after this cycle's deadline (the loop woke late)
        # belongs to the next cycle; it waits here
        self._carry = wire.new_command()
        self._carry_id = -1
        self._has_carry = False
        self._last_bytes = b""  # the last command run (arrival: copies of it are duplicates)

    @property
    def late_arrivals(self) -> int:
        """Commands that came after this cycle's deadline, in its drain (they run in the next)."""
        return self._carry_arrived

    def start_motion(self) -> None:
        """StartMove: commands are taken from now on; answers to the states before are stale."""
        self.open = True
        self.executed = 0
        self.last_executed_id = self.last_sent_id

    def restart_ids(self) -> None:
        """message_id starts again at 0 (a reboot that resets it)."""
        self.last_sent_id = -1
        self.last_executed_id = -1

    def close(self) -> None:
        """The motion ended: no command is a candidate any more."""
        self.open = False
        self.has_candidate = self._has_carry = False
        self._samples = self._carry_samples = 0
        self.arrived = self._carry_arrived = 0

    def offer(self, data, late: bool = False) -> None:
        """A datagram arrived: keep it if it is the best command for its cycle. `late`: it
        arrived after this cycle's deadline (the loop woke late), so it belongs to the next."""
        c = self.counters
        c["commands_received"] += 1
        if self.open:
            if late:
                self._carry_arrived += 1
            else:
                self.arrived += 1
        if self.arrival and self.open and self.executed == 0 \
                and len(data) == wire.COMMAND_SIZE \
                and int.from_bytes(data[:8], "big") < self.last_sent_id:
            # the vendor's start burst (~100 answers in one drain): skipped before decoding,
            # so that the cycle stays short
            c["stale_at_start"] += 1
            return
        try:
            wire.decode_command(data, out=self._incoming)
        except wire.WireError:
            c["malformed_udp"] += 1
            return
        if not self.open:
            c["idle_commands"] += 1
            return
        cid = int(self._incoming["message_id"])
        if self.arrival:
            self._offer_arrival(cid, late)
        else:
            self._offer_first_per_id(cid)

    def _offer_arrival(self, cid: int, late: bool) -> None:
        """The newest arrival runs, whatever its id; at a motion's start only an answer to the
        newest state sent counts, until one has run (the vendor client's burst of answers to
        queued states ends with it: an answer to the state before could start the motion with
        the rest of the burst, several samples, still to come)."""
        c = self.counters
        newest = self.last_sent_id
        if cid > newest:
            c["future_commands"] += 1
            return
        if self.executed == 0:
            if cid < newest:
                c["stale_at_start"] += 1
                return
        elif cid < self.last_executed_id:
            c["stale_commands"] += 1  # older than one already run (reordered on the way)
            return
        elif cid != self.last_executed_id and cid < newest - 1:
            # an answer that came too late (to a state before the last two; a resend repeats
            # the id that ran last): it does not run, but it was one of the client's samples
            c["stale_commands"] += 1
            if late:
                self._carry_samples += 1
            else:
                self._samples += 1
            return
        elif cid == self.last_executed_id and self._incoming.tobytes() == self._last_bytes:
            c["duplicate_commands"] += 1  # a copy made on the way (a resend has a new sample)
            return
        if late:
            if self._has_carry:
                if cid < self._carry_id:
                    c["stale_commands"] += 1
                    return
                c["superseded"] += 1
            self._incoming, self._carry = self._carry, self._incoming
            self._carry_id = cid
            self._has_carry = True
            self._carry_samples += 1
            return
        if self.has_candidate:
            if cid < self.candidate_id:
                c["stale_commands"] += 1
                return
            if cid == self.candidate_id and self._incoming.tobytes() == self.candidate.tobytes():
                c["duplicate_commands"] += 1  # a copy made on the way
                return
            c["superseded"] += 1
        self._incoming, self.candidate = self.candidate, self._incoming
        self.candidate_id = cid
        self.has_candidate = True
        self._samples += 1

    def _offer_first_per_id(self, cid: int) -> None:
        c = self.counters
        newest = self.last_sent_id
        if cid > newest:
            c["future_commands"] += 1
            return
        if cid < newest - 1:
            c["stale_commands"] += 1
            return
        if cid <= self.last_executed_id:
            c["duplicate_commands"] += 1
            return
        if self.has_candidate:
            if cid < self.candidate_id:
                c["stale_commands"] += 1
                return
            c["duplicate_commands" if cid == self.candidate_id else "stale_commands"] += 1
        self._incoming, self.candidate = self.candidate, self._incoming
        self.candidate_id = cid
        self.has_candidate = True

    def take(self) -> int:
        """The candidate runs in this cycle: book it, and return its time in cycles.

        Arrival: the client's time, counted in its samples (one per command it sends, 1 ms
        apart in its clock): the commands that arrived for this cycle, superseded ones
        included, or the states that went out since the last command ran (its id minus that
        one's) when that is more (commands lost on the way). For a client in step with a
        controller that is never late both are the cycles elapsed; unlike the cycles they stay
        true when this simulator wakes late (a state sent late sets off the client's 1 ms
        resend just before its answer: two samples in one cycle) or stalls (several samples in
        one cycle). First-per-id: the id of the state it answers."""
        cid = self.candidate_id
        if self.arrival:
            if self.executed == 0:
                self._stamp = 0
            else:
                if cid == self.last_executed_id:
                    self.counters["resends_executed"] += 1
                self._stamp += max(self._samples, cid - self.last_executed_id)
            self._samples = 0
            self._last_bytes = self.candidate.tobytes()  # to tell a copy on the way from a resend
        else:
            self._stamp = cid
        self.last_executed_id = cid
        self.counters["commands_executed"] += 1
        self.executed += 1
        return self._stamp

    def next_cycle(self) -> None:
        """The command that arrived after the last deadline is the next cycle's first candidate."""
        if self.arrival and self.open and self._has_carry:
            self.candidate, self._carry = self._carry, self.candidate
            self.candidate_id = self._carry_id
            self.has_candidate = True
            self._has_carry = False
        else:
            self.has_candidate = self._has_carry = False
        self._samples = self._carry_samples if self.has_candidate else 0
        self._carry_samples = 0
        self.arrived = self._carry_arrived
        self._carry_arrived = 0

