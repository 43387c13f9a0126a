"""Build the sensor FMU (``python -m sensor_fmu build --links N --output FILE.fmu``).

:func:`build_sensor_fmu` is the programmatic entry point; :func:`sensor_variable_meta` is the interface
(documented variable by variable in docs/fmi_sensor.md); the model description is completed by
:mod:`plant_fmu.fmubuild`, like the plant's and the controller's.
"""
from __future__ import annotations

from pathlib import Path

from plant_fmu.fmubuild import FmuBuildError, build_fmu

from .sensor import DEFAULT_COUNTS, default_parameters, parameter_kinds, validate_parameters

__all__ = ["build_sensor_fmu", "sensor_variable_meta", "SLAVE_SOURCE", "FmuBuildError"]

#: the pythonfmu slave module bundled into the FMU
SLAVE_SOURCE = Path(__file__).with_name("fmu_slave.py")


def sensor_variable_meta(n: int) -> dict:
    """``{name: (unit, description)}`` of every sensor FMU variable for n joints."""
    meta = {}
    for i in range(1, n + 1):
        meta[f"q[{i}]"] = ("rad", f"the plant's exact angle q[{i}] at the communication point")
    for i in range(1, n + 1):
        meta[f"qd[{i}]"] = ("rad/s", f"the plant's exact rate qd[{i}] at the communication point")
    meta["steps"] = (None, "the plant's heel strikes so far (its output steps)")
    for i in range(1, n + 1):
        meta[f"q_meas[{i}]"] = ("rad", f"measured angle of joint {i}: q[{i}] quantized to counts[{i}] per "
                                       f"revolution plus noise_std[{i}] Gaussian noise, delay samples late, held "
                                       f"over a dropout")
    for i in range(1, n + 1):
        meta[f"qd_meas[{i}]"] = ("rad/s", f"measured rate of joint {i} (a tachometer, optional): qd[{i}] plus "
                                          f"rate_noise_std[{i}] Gaussian noise, delayed and held like q_meas")
    meta["contact"] = (None, "contact switch: the heel strikes counted (the input steps), delayed and held like "
                             "q_meas, so it tells which stance leg the angles q_meas refer to")
    for i in range(1, n + 1):
        meta[f"counts[{i}]"] = (None, f"encoder counts per revolution of joint {i} (default {DEFAULT_COUNTS}; "
                                      f"0: no quantization); error <= pi/counts rad")
    for i in range(1, n + 1):
        meta[f"noise_std[{i}]"] = ("rad", f"standard deviation of the Gaussian noise on q_meas[{i}] (default 0)")
    for i in range(1, n + 1):
        meta[f"rate_noise_std[{i}]"] = ("rad/s", f"standard deviation of the Gaussian noise on qd_meas[{i}] "
                                                 f"(default 0)")
    meta["delay"] = (None, "transport delay in communication points: the outputs at t_k are the sample of "
                           "t_(k - delay) (default 0: direct feed-through)")
    meta["dropout"] = ("1", "probability per communication point (after the first) that the outputs hold their "
                            "previous values (default 0)")
    meta["seed"] = (None, "seed of the noise and the dropouts: sample k draws from a generator seeded by "
                          "(seed, k), so runs are reproducible (default 0)")
    return meta


def build_sensor_fmu(n: int, output, **overrides) -> Path:
    """Build the sensor FMU for n joints and return its path.

    Parameters
    ----------
    n : int
        Number of joints (the plant's links), >= 1.
    output : str or Path
        Destination ``.fmu`` file.
    **overrides
        New parameter start values by FMU name (``counts[2]=1024``, ``delay=1``).

    Raises
    ------
    SensorParameterError
        An invalid n or parameter (named).
    FmuBuildError
        The FMU cannot be written or fails validation.
    """
    params = default_parameters(n)
    params = validate_parameters({**params, **overrides}, int(n))
    n = int(n)
    meta = sensor_variable_meta(n)
    inputs = [f"{w}[{i}]" for w in ("q", "qd") for i in range(1, n + 1)] + ["steps"]
    outputs = [f"{w}[{i}]" for w in ("q_meas", "qd_meas") for i in range(1, n + 1)] + ["contact"]
    pars = list(parameter_kinds(n))
    return build_fmu(
        SLAVE_SOURCE, "SensorSlave", output,
        bundled_packages=("sensor_fmu", "plant_fmu"),
        config={"kind": "sensor", "n": n, "parameters": params},
        meta=meta,
        # delay = 0 feeds the inputs through (a parameter: declared for every delay)
        output_dependencies={o: inputs for o in outputs},
        initial_unknown_dependencies={o: inputs + pars for o in outputs},
        model_name=f"ga_walker_sensor_{n}joint",
        description=(f"Encoders of a planar {n}-link: angles quantized to counts per revolution, Gaussian "
                     f"noise (seeded), a transport delay in samples, dropouts, a contact switch (ga-walker)"),
        default_experiment={"startTime": 0.0, "stopTime": 1.0, "stepSize": 1e-3},
    )
