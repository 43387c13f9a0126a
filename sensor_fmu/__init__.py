"""The sensor FMU: encoders between the plant and the controller.

:mod:`sensor_fmu.sensor` is the library (quantization, Gaussian noise, a transport delay in samples,
dropouts, the contact switch); :mod:`sensor_fmu.fmu_slave` is the thin pythonfmu wrapper (one library
call per step); :mod:`sensor_fmu.build` builds it (``python -m sensor_fmu build --links N --output F.fmu``).
"""
