"""Fuzzing and robustness sweeps (the lab: nothing here flies).

* :mod:`~flightsvc.lab.fuzz.mavlink`: harnesses for the sans-IO MAVLink code (the codec's parse of
  arbitrary bytes, the camera component's command handling, the gimbal-manager client), each
  checking its invariants on one input, and the seed corpus of valid frames;
* :mod:`~flightsvc.lab.fuzz.campaign`: coverage-guided runs of those harnesses with atheris, one
  subprocess per target (:mod:`~flightsvc.lab.fuzz.worker`), and what libFuzzer reported;
* :mod:`~flightsvc.lab.fuzz.files`: truncated, bit-flipped and wrong-typed inputs for every file
  reader, each outcome classified (clean error naming the file, read, or a leak);
* :mod:`~flightsvc.lab.fuzz.live`: hostile datagrams thrown at a running service (a child
  process) while the mock ground station tracks, and what the ground station sees meanwhile.

This package imports nothing on import: the atheris worker must instrument the code under test
before it is imported. Run from ``flightsvc fuzz mavlink`` / ``flightsvc fuzz files`` /
``flightsvc fuzz live``.
"""
