"""Benchmark suites for ``python -m pico_lab task=bench``.

A suite is a function ``suite(cfg) -> list[dict]`` registered as kind ``bench``; each row is one
measurement (``name``, ``value``, ``unit`` and any context columns). Speed and memory figures are
reported from here, never asserted by timed unit tests.
"""
