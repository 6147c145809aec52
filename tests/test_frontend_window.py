import numpy as np

from egst_graph.frames import UltrasonicFrame
from frontend.window import ECHO, MAX_AGE, MISSING, Window


def _frame(k: int) -> UltrasonicFrame:
    """Frame k: every sensor read 1 + k / 10 m, 0.01 k s before the frame's stamp."""
    return UltrasonicFrame(k, 10.0 + k, np.full(2, 1.0 + k / 10), np.full(2, 10.0 + k - 0.01 * k))


def test_the_window_holds_the_last_frames_oldest_first_with_the_motions_between_them():
    w = Window(4, 2)
    for k in range(7):
        w.push(_frame(k))
        w.set_motion([k, -k, 0.1 * k])  # ignored for the first frame after a reset
        a = w.arrays()
        held = list(range(max(0, k - 3), k + 1))
        pad = 4 - len(held)
        assert (a["state"][:pad] == MISSING).all() and (a["state"][pad:] == ECHO).all()
        assert (a["range"][:pad] == 0).all() and np.array_equal(
            a["range"][pad:], np.array([[1.0 + j / 10] * 2 for j in held], np.float32)
        )
        assert (a["age"][:pad] == MAX_AGE).all()
        assert np.allclose(a["age"][pad:, 0], [0.01 * j for j in held])
        # motion into window rows 1 and 2: zero for padding and for frame 0
        into = {j: np.array([j, -j, 0.1 * j], np.float32) if j > 0 else np.zeros(3) for j in held}
        rows = [None] * pad + held
        want = np.array([into[j] if j is not None else np.zeros(3) for j in rows[1:3]], np.float32)
        assert np.array_equal(a["motion"], want), (k, a["motion"])
    a["state"][:] = 0  # the arrays are the caller's: the window is not changed through them
    assert (w.arrays()["state"] == ECHO).all()
    w.reset()
    w.push(_frame(9))
    w.set_motion([5.0, 5.0, 5.0])
    a = w.arrays()
    assert (a["state"][:3] == MISSING).all() and (a["motion"] == 0).all()
