"""A fixed-time traffic-signal controller: phases cycle green -> yellow -> all red, from an offset."""

from __future__ import annotations

from rl_prior.data.sim.layouts import Phase
from rl_prior.maps.lane_graph import SignalState


class SignalController:
    """State of every signal at time ``t`` (s) for a cycle of ``phases`` started ``offset_s`` earlier."""

    def __init__(self, phases: list[Phase], signal_ids: list[int], offset_s: float = 0.0) -> None:
        self.phases = phases
        self.signal_ids = list(signal_ids)
        self.offset_s = offset_s
        self.cycle_s = sum(p.green_s + p.yellow_s + p.all_red_s for p in phases)

    def red_episode(self, signal: int, t: float) -> int:
        """Which red stretch of ``signal`` time ``t`` falls in: cycles counted from the signal's own green."""
        start = 0.0
        for phase in self.phases:
            if signal in phase.signals:
                break
            start += phase.green_s + phase.yellow_s + phase.all_red_s
        return int((t + self.offset_s - start) // self.cycle_s)

    def red_remaining(self, signal: int, t: float) -> float:
        """Seconds until ``signal`` next turns green (0 if it is not red at ``t``)."""
        if self.states(t)[signal] is not SignalState.RED:
            return 0.0
        start = 0.0
        for phase in self.phases:
            if signal in phase.signals:
                break
            start += phase.green_s + phase.yellow_s + phase.all_red_s
        return (start - (t + self.offset_s)) % self.cycle_s

    def states(self, t: float) -> dict[int, SignalState]:
        out = dict.fromkeys(self.signal_ids, SignalState.RED)
        if not self.phases:
            return out
        u = (t + self.offset_s) % self.cycle_s
        for phase in self.phases:
            length = phase.green_s + phase.yellow_s + phase.all_red_s
            if u < length:
                if u < phase.green_s:
                    state = SignalState.GREEN
                elif u < phase.green_s + phase.yellow_s:
                    state = SignalState.YELLOW
                else:
                    state = SignalState.RED
                for sig in phase.signals:
                    out[sig] = state
                break
            u -= length
        return out
