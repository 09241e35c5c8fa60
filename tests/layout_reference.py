"""The flat observation's blocks sliced by hand, in the documented order (xy, xy*, Z, Z*, visible, the previous
action), apart from the env's ObservationLayout: what the sensor tests read the observation with."""

import numpy as np


def blocks(obs: np.ndarray, n: int = 4) -> dict[str, np.ndarray]:
    o = obs.astype(np.float64)
    return {
        "xy": o[:, : 2 * n].reshape(-1, n, 2),
        "xy_star": o[:, 2 * n : 4 * n].reshape(-1, n, 2),
        "z": o[:, 4 * n : 5 * n],
        "z_star": o[:, 5 * n : 6 * n],
        "visible": o[:, 6 * n : 7 * n],
        "action": o[:, 7 * n :],
    }
