"""Performance measures of a run, from arrays alone (numpy, no ROS), and the paper's RMSE tables.

Everything here is in SI (rad, N·m); degrees belong to the reporting edge (the paper's Tables 3-8
are in degrees). Arrays are samples x joints (N x 4). Non-finite samples are left out per column,
so a lost sample (NaN) does not poison a whole run.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from par4_msgs_py.wiring import N_JOINTS, SYNC_PAIRS


def sync_matrix() -> np.ndarray:
    """T of eq. 12: e_s = T e, row k = +1 at joint i, -1 at joint j for the pair (i, j) of eq. 11."""
    t = np.zeros((len(SYNC_PAIRS), N_JOINTS))
    for k, (i, j) in enumerate(SYNC_PAIRS):
        t[k, i], t[k, j] = 1.0, -1.0
    return t


SYNC_T = sync_matrix()


def _cols(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return a.reshape(-1, 1) if a.ndim == 1 else a


def _finite_mean(x: np.ndarray) -> np.ndarray:
    finite = np.isfinite(x)
    n = finite.sum(axis=0)
    total = np.where(finite, x, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def rmse(desired: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Eq. 39, per column: sqrt(1/n sum (s_i - o_i)^2)."""
    d = _cols(desired) - _cols(observed)
    return np.sqrt(_finite_mean(d * d))


def tracking_errors(q_d: np.ndarray, q: np.ndarray) -> np.ndarray:
    """e = q_d - q (eq. 11's e_i), N x 4 (or one sample, 4)."""
    return np.asarray(q_d, dtype=float) - np.asarray(q, dtype=float)


def sync_errors(e: np.ndarray) -> np.ndarray:
    """e_s = T e (eq. 11-12), N x 4 (or one sample, 4): pair k = e_i - e_j for SYNC_PAIRS[k]."""
    return np.asarray(e, dtype=float) @ SYNC_T.T


def tracking_rmse(q_d: np.ndarray, q: np.ndarray) -> np.ndarray:
    return rmse(q_d, q)


def sync_rmse(q_d: np.ndarray, q: np.ndarray) -> np.ndarray:
    es = sync_errors(tracking_errors(q_d, q))
    return rmse(es, np.zeros_like(es))


def max_abs(x: np.ndarray) -> np.ndarray:
    a = np.abs(_cols(x))
    m = np.where(np.isfinite(a), a, -np.inf).max(axis=0, initial=-np.inf)
    return np.where(np.isneginf(m), np.nan, m)


def rms(x: np.ndarray) -> np.ndarray:
    a = _cols(x)
    return np.sqrt(_finite_mean(a * a))


def saturation_fraction(tau: np.ndarray, limit: float | np.ndarray, rel_tol: float = 1e-9) -> np.ndarray:
    """Fraction of samples with |tau| at (or beyond) the torque limit, per joint; NaN for a joint
    whose limit is unknown (NaN)."""
    a = np.abs(_cols(tau))
    lim = np.broadcast_to(np.asarray(limit, dtype=float), a.shape[1:])
    sat = np.where(np.isfinite(a) & ~np.isnan(lim), a >= lim * (1.0 - rel_tol), np.nan)
    return _finite_mean(sat)


@dataclass(frozen=True)
class Metrics:
    """Per-joint (or per-pair) measures of one run, in rad and N·m."""

    tracking_rmse: np.ndarray
    sync_rmse: np.ndarray
    max_tracking_error: np.ndarray
    max_sync_error: np.ndarray
    rms_torque: np.ndarray
    saturation: np.ndarray
    samples: int


def summarize(q_d: np.ndarray, q: np.ndarray, tau: np.ndarray, torque_limit: float | np.ndarray) -> Metrics:
    e = tracking_errors(q_d, q)
    es = sync_errors(e)
    return Metrics(
        tracking_rmse=rmse(q_d, q),
        sync_rmse=rmse(es, np.zeros_like(es)),
        max_tracking_error=max_abs(e),
        max_sync_error=max_abs(es),
        rms_torque=rms(tau),
        saturation=saturation_fraction(tau, torque_limit),
        samples=int(e.shape[0]),
    )


# --- the paper's numbers (section 4, RMSE in degrees) -------------------------------------------

PAPER_TABLES: dict[int, dict[str, dict[str, list[float]]]] = {
    1: {  # Tables 3 and 4: nominal
        "tracking": {"pd": [0.2493, 0.2590, 0.2393, 0.2357], "spd": [0.2397, 0.2537, 0.2333, 0.2355],
                     "spd_tde": [0.0216, 0.0207, 0.0218, 0.0270]},
        "sync": {"pd": [0.1781, 0.1834, 0.1233, 0.1437], "spd": [0.1328, 0.1530, 0.1100, 0.1342],
                 "spd_tde": [0.0264, 0.0275, 0.0271, 0.0297]},
    },
    2: {  # Tables 5 and 6: 2 kg payload
        "tracking": {"pd": [0.3590, 0.3525, 0.3062, 0.3618], "spd": [0.3400, 0.3452, 0.3032, 0.3602],
                     "spd_tde": [0.0271, 0.0253, 0.0260, 0.0285]},
        "sync": {"pd": [0.2308, 0.2408, 0.1512, 0.1767], "spd": [0.1837, 0.1975, 0.1310, 0.1704],
                 "spd_tde": [0.0337, 0.0305, 0.0324, 0.0364]},
    },
    3: {  # Tables 7 and 8: motor efficiency loss, printed identical to Tables 5 and 6
        "tracking": {"pd": [0.3590, 0.3525, 0.3062, 0.3618], "spd": [0.3400, 0.3452, 0.3032, 0.3602],
                     "spd_tde": [0.0271, 0.0253, 0.0260, 0.0285]},
        "sync": {"pd": [0.2308, 0.2408, 0.1512, 0.1767], "spd": [0.1837, 0.1975, 0.1310, 0.1704],
                 "spd_tde": [0.0337, 0.0305, 0.0324, 0.0364]},
    },
}
PAPER_TABLE_NUMBERS: dict[int, tuple[int, int]] = {1: (3, 4), 2: (5, 6), 3: (7, 8)}
# Cases whose printed tables are a copy of another case's, digit for digit: not a usable reference.
PAPER_DUPLICATES: dict[int, int] = {3: 2}
PAPER_NOTE = (
    "The paper prints Tables 7-8 (case 3, motor efficiency loss) identical digit for digit to "
    "Tables 5-6 (case 2, 2 kg payload), almost certainly a copy error; case 3 is therefore shown "
    "beside those numbers but not compared against them."
)


def paper_case(label: str) -> int | None:
    """'case2_payload', 'case 2', '2' -> 2; None when the label names no case of the paper."""
    m = re.search(r"(?:^|case[\s_-]*)([123])(?!\d)", label.strip().lower())
    return int(m.group(1)) if m else None


def paper_reference(case: int | None, kind: str, controller: str) -> list[float] | None:
    """The paper's RMSE (deg) for a case/kind ('tracking'|'sync')/controller, if it prints one."""
    if case is None:
        return None
    return PAPER_TABLES.get(case, {}).get(kind, {}).get(controller)


def comparable(case: int | None) -> bool:
    """Whether the paper's table for `case` is a genuine reference (not a duplicated one)."""
    return case in PAPER_TABLES and case not in PAPER_DUPLICATES
