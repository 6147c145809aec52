"""The sliding window: the K most recent ultrasonic frames as explicit, network-ready arrays.

A reading is never turned into a fake distance. Each one becomes a *state* (echo, no echo
within range, too close, invalid, or missing: the sensor never reported, its latest reading is
older than ``MAX_AGE`` (a dead sensor), or the frame is before the start of the recording), a
range that only means something for echoes, and its age.

The window also carries the motions between its frames (``motions[i]`` = pose of frame i+1 in
frame i). During training they come from motion capture, at inference from the pose head's own
earlier outputs: that is the ego-motion compensation that lets the generator use a longer
window (FEASIBILITY: the sweep of the cones over the scene is what holds the information).
"""

from __future__ import annotations

import numpy as np

from egst_graph.frames import UltrasonicFrame

ECHO, NO_ECHO, TOO_CLOSE, INVALID, MISSING = range(5)
N_STATES = 5
MAX_AGE = 2.0  # s; older readings are missing (a dead sensor), and it keeps the feature bounded


def encode_readings(
    ranges: np.ndarray, ages: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SPEC-encoded ranges and their ages -> (state int8, range m (0 unless echo), age s)."""
    ranges = np.asarray(ranges, np.float64)
    ages = np.asarray(ages, np.float64)
    state = np.full(ranges.shape, INVALID, np.int8)
    state[ranges == np.inf] = NO_ECHO  # (== : a third of isposinf's time on a frame)
    state[ranges == -np.inf] = TOO_CLOSE
    echo = np.isfinite(ranges)
    state[echo] = ECHO
    present = ages <= MAX_AGE  # not: never reported (stamp -inf), dead, or a nan stamp
    state[~present] = MISSING
    rng = np.where(echo & present, ranges, 0.0)
    age = np.where(present, np.clip(ages, 0.0, MAX_AGE), MAX_AGE)
    return state, rng.astype(np.float32), age.astype(np.float32)


class Window:
    """The last ``size`` frames of one stream, with the motions between them.

    ``push(frame)`` adds the newest frame; ``set_motion(m)`` records the motion into it once the
    pose head has estimated it. ``arrays()`` gives the batch-1 network input.
    """

    def __init__(self, size: int, n_sensors: int) -> None:
        if size < 3:
            raise ValueError(f"window size must be at least 3 frames (K >= 2), got {size}")
        self.size = size
        self.n_sensors = n_sensors
        # rows oldest first, per row the next push overwrites
        self._oldest_first = [np.roll(np.arange(size), -k) for k in range(size)]
        self.reset()

    def reset(self) -> None:
        # The network input as a ring of rows: a push overwrites the oldest row, arrays() reads
        # them oldest first (no rebuild per frame); rows never pushed are missing, motion zero.
        self._held = 0  # frames pushed since the reset, up to size
        self._next = 0  # the row the next push overwrites: the oldest
        self._state = np.full((self.size, self.n_sensors), MISSING, np.int8)
        self._range = np.zeros((self.size, self.n_sensors), np.float32)
        self._age = np.full((self.size, self.n_sensors), MAX_AGE, np.float32)
        self._motion = np.zeros((self.size, 3), np.float32)  # into each frame, zero until known

    def push(self, frame: UltrasonicFrame) -> None:
        if len(frame.ranges) != self.n_sensors:
            raise ValueError(
                f"frame {frame.index} has {len(frame.ranges)} readings, "
                f"the window expects {self.n_sensors} sensors"
            )
        row = self._next
        self._state[row], self._range[row], self._age[row] = encode_readings(
            frame.ranges, frame.ages
        )
        self._motion[row] = 0.0
        self._next = (row + 1) % self.size
        self._held = min(self._held + 1, self.size)

    def set_motion(self, motion: np.ndarray) -> None:
        """The motion from the previous frame into the newest one."""
        if self._held < 2:
            return  # the first frame has no previous one: nothing to compensate with
        self._motion[self._next - 1] = motion  # the newest row (-1: the last)

    def arrays(self) -> dict[str, np.ndarray]:
        """state/range/age ``(size, N)`` oldest first (missing frames padded at the front) and
        ``motion (size - 2, 3)``: the known motions between frames 0..size-2 (the motion into
        the oldest frame leads out of the window; into the first one pushed, it is zero)."""
        rows = self._oldest_first[self._next]
        return {
            "state": self._state[rows],
            "range": self._range[rows],
            "age": self._age[rows],
            "motion": self._motion[rows[1:-1]],
        }
