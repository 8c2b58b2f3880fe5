"""Monte-Carlo rehearsal of a calibration: simulated arms through the complete default pipeline.

Each trial draws a true arm (every generalized error normal, 1 mm and 0.2 deg, as
:func:`identification.simulation.random_errors`) and an instrument 2-3 m away turned at
random (:func:`~identification.simulation.random_instrument`), measures the planned poses
with normal noise, displaces a fraction of the rows by 2-10 mm (blunders), and calibrates
with :func:`identification.workflow.calibrate_measurements`, the function ``calibrate``
runs (registration, outliers, identification, every default). The calibrated prediction
is compared with the true positions at random held-out poses within the joint limits.

Over the trials: the distribution of held-out RMS and its coverage, the fraction of
trials whose held-out RMS stays below the predicted 95% bound
(:func:`identification.accuracy.predict_accuracy`, ``rms_bound95_mm``): about 95% when
the prediction is right. A trial whose fit left rows out as blunders is judged against the
bound of the poses it kept.

Trial k's random numbers come from ``SeedSequence(seed).spawn(T)[k]``, so a trial gives
the same result wherever it runs: in this process, in local worker processes
(:func:`identification.workers.process_pool`, one BLAS thread each, ended at once on an
interrupt) or on a Dask cluster (``scheduler``: a ``tcp://HOST:PORT`` address or a
``dask.distributed`` cluster object); the results are in trial order.
"""

from __future__ import annotations

import functools
import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, ParameterError

from .threads import single_blas_thread

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

__all__ = ["RehearsalSetup", "Trial", "Rehearsal", "check_scheduler_address", "rehearse", "run_trial"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RehearsalSetup:
    """What every trial shares (picklable: the robot travels as its URDF path and tool frame)."""

    q_rad: Array
    urdf: str | None = None
    """None: the bundled TA-40."""
    tool_frame: str | None = None
    noise_mm: float = 0.05
    outlier_fraction: float = 0.0
    n_heldout: int = 200
    translation_mm: float = 1.0
    rotation_deg: float = 0.2

    def __post_init__(self) -> None:
        if not 0 <= self.outlier_fraction < 0.5:
            raise ParameterError(f"the outlier fraction must be in [0, 0.5), got {self.outlier_fraction}")
        if not (np.isfinite(self.noise_mm) and self.noise_mm > 0):
            raise ParameterError(f"the noise must be a positive number of mm, got {self.noise_mm}")


@dataclass(frozen=True)
class Trial:
    index: int
    heldout_rms_mm: float
    """NaN when the calibration failed (``failure`` says why)."""
    outliers_injected: int
    outliers_found: int
    failure: str = ""
    bound95_mm: float = float("nan")
    """The predicted 95% bound for the poses this fit kept, where it left rows out (NaN: it
    kept every pose, and the rehearsal's own bound applies)."""


@dataclass(frozen=True)
class Rehearsal:
    trials: tuple[Trial, ...]
    predicted_rms_mm: float
    predicted_bound95_mm: float

    @property
    def heldout_rms_mm(self) -> Array:
        return np.array([t.heldout_rms_mm for t in self.trials])

    @property
    def coverage(self) -> float:
        """Fraction of trials whose held-out RMS is below their predicted 95% bound (that of the
        poses the fit kept; failures miss)."""
        values = self.heldout_rms_mm
        bounds = np.array([t.bound95_mm for t in self.trials])
        bounds = np.where(np.isfinite(bounds), bounds, self.predicted_bound95_mm)
        return float(np.mean(np.where(np.isfinite(values), values, np.inf) <= bounds))

    @property
    def failures(self) -> int:
        return sum(1 for t in self.trials if t.failure)


@functools.cache
def _robot(urdf: str | None, tool_frame: str | None) -> Robot:
    from .workflow import load_robot

    return load_robot(urdf, tool_frame)


@single_blas_thread
def run_trial(setup: RehearsalSetup, index: int, seed: np.random.SeedSequence) -> Trial:
    """One simulated arm through the default pipeline (module docstring)."""
    from .data import MeasurementSet
    from .kinematic_errors import ErrorModel
    from .metrics import rms
    from .simulation import random_errors, random_instrument
    from .workflow import calibrate_measurements

    robot = _robot(setup.urdf, setup.tool_frame)
    em = ErrorModel(robot)
    rng = np.random.default_rng(seed)
    true_x = random_errors(em, rng, setup.translation_mm, setup.rotation_deg)
    instrument = random_instrument(rng)
    q = np.asarray(setup.q_rad, float)
    measured = instrument.apply(em.positions_mm(true_x, q)) + rng.normal(0.0, setup.noise_mm, (len(q), 3))
    n_bad = int(round(setup.outlier_fraction * len(q)))
    bad = rng.choice(len(q), n_bad, replace=False)
    direction = rng.normal(size=(n_bad, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    measured[bad] += direction * rng.uniform(2.0, 10.0, (n_bad, 1))
    q_heldout = em.random_configurations(setup.n_heldout, seed=int(rng.integers(2**31)))
    truth = instrument.apply(em.positions_mm(true_x, q_heldout))
    try:
        data = MeasurementSet(q, measured, f"<rehearsal trial {index + 1}>")
        calibration = calibrate_measurements(robot, data, model="geometric")  # the prediction's model
    except CalibrationError as err:
        return Trial(index, float("nan"), n_bad, 0, str(err))
    if not calibration.result.converged:
        return Trial(index, float("nan"), n_bad, len(calibration.outliers), "the fit did not converge")
    heldout_rms = rms(calibration.result.predict_mm(q_heldout) - truth)
    bound = float("nan")
    if calibration.outliers:  # fewer poses than planned: their own, wider, bound
        from .accuracy import predict_accuracy

        kept = np.setdiff1d(np.arange(len(q)), [o.row - 1 for o in calibration.outliers])
        bound = predict_accuracy(em, q[kept], setup.noise_mm).rms_bound95_mm
    return Trial(index, heldout_rms, n_bad, len(calibration.outliers), bound95_mm=bound)


def _worker_start() -> None:
    """A worker: one BLAS thread (the environment, for a fresh interpreter; ``run_trial``'s
    scope otherwise), and quiet: the per-stage log of each trial's calibration is not the
    rehearsal's progress (a forked worker inherits the command line's log handler)."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    logger = logging.getLogger("identification")
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
    logger.setLevel(logging.WARNING)


def _run_local(setup: RehearsalSetup, seeds: list[np.random.SeedSequence], workers: int,
               progress: Callable[[], None] | None) -> list[Trial]:
    if workers == 1:
        out = []
        for k, s in enumerate(seeds):
            out.append(run_trial(setup, k, s))
            if progress:
                progress()
        return out
    from concurrent.futures import as_completed

    from .workers import process_pool

    with process_pool(workers, _worker_start) as pool:  # Ctrl-C, SIGTERM: no worker outlives the call
        futures = {pool.submit(run_trial, setup, k, s): k for k, s in enumerate(seeds)}
        results: dict[int, Trial] = {}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            if progress:
                progress()
    return [results[k] for k in range(len(seeds))]


CONNECT_TIMEOUT_S = 5.0
"""How long a Dask scheduler is tried before the rehearsal gives up, in one line."""

CLOSE_TIMEOUT_S = 2.0
"""How long closing the Dask client may take (an interrupt, a scheduler gone)."""

SCHEDULER_ADDRESS = re.compile(r"tcp://(?:[A-Za-z0-9][A-Za-z0-9.\-]*|\[[0-9A-Fa-f:.]+\]):(\d{1,5})")
"""A Dask scheduler's address on the command line: tcp://HOST:PORT (HOST a name, an IPv4
address or an IPv6 one in brackets)."""


def check_scheduler_address(text: str) -> str:
    """``text`` if it is ``tcp://HOST:PORT`` with a port in 1..65535, else ParameterError."""
    match = SCHEDULER_ADDRESS.fullmatch(text)
    if match is None or not 1 <= int(match[1]) <= 65535:
        raise ParameterError(f"--scheduler must be a Dask scheduler's address tcp://HOST:PORT "
                             f"(port 1-65535), got {text!r}")
    return text


def _run_dask(setup: RehearsalSetup, seeds: list[np.random.SeedSequence], scheduler: object,
              progress: Callable[[], None] | None) -> list[Trial]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError as err:
        raise CalibrationError("--scheduler needs dask.distributed: "
                               "pip install 'ta40-calib[cluster]'") from err
    address = scheduler if isinstance(scheduler, str) else getattr(scheduler, "scheduler_address", scheduler)
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except Exception as err:  # OSError, TimeoutError, ValueError of an address Dask cannot read
        raise CalibrationError(f"cannot reach the Dask scheduler at {address} within {CONNECT_TIMEOUT_S:g} s "
                               f"({err.__class__.__name__}: {err})") from err
    try:
        futures = client.map(run_trial, [setup] * len(seeds), range(len(seeds)), seeds, pure=False)
        if progress:
            for _ in as_completed(futures):
                progress()
        return list(client.gather(futures))
    finally:  # the scheduler forgets the trials of a client that is gone, an interrupted one's too
        client.close(timeout=CLOSE_TIMEOUT_S)


def rehearse(setup: RehearsalSetup, trials: int, seed: int = 0, workers: int | None = None,
             scheduler: object | None = None, progress: Callable[[], None] | None = None) -> Rehearsal:
    """``trials`` simulated calibrations of ``setup`` and the prediction they test.

    ``workers`` local processes (default: every core; 1 runs in this process), or the Dask
    cluster at ``scheduler``. ``progress`` is called once per finished trial.

    Args:
        setup: The arm, poses, noise and options of the calibration to rehearse.
        trials: How many simulated calibrations (>= 1).
        seed: Seed of the trials' true arms and noise.
        workers: Local processes; None: every core.
        scheduler: A Dask scheduler's address; None: local processes.
        progress: Called once per finished trial; None: nothing.

    Returns:
        The trials and the predicted RMS and 95% bound they test.
    """
    from .accuracy import predict_accuracy
    from .kinematic_errors import ErrorModel

    if trials < 1:
        raise ParameterError(f"the number of trials must be at least 1, got {trials}")
    em = ErrorModel(_robot(setup.urdf, setup.tool_frame))
    prediction = predict_accuracy(em, setup.q_rad, setup.noise_mm)
    seeds = np.random.SeedSequence(seed).spawn(trials)
    if scheduler is not None:
        results = _run_dask(setup, seeds, scheduler, progress)
    else:
        results = _run_local(setup, seeds, min(workers or os.cpu_count() or 1, trials), progress)
    return Rehearsal(tuple(results), prediction.rms_mm, prediction.rms_bound95_mm)
