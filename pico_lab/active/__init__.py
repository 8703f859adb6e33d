"""Active canonicalization (paper §3.6, Algorithm 1, §4.4).

- :mod:`~pico_lab.active.poses`       object poses (turntable angle + tilt) and the trained pose range
- :mod:`~pico_lab.active.env`         the environment interface (reset to a case, observe, candidates, move); the
                                      ``env`` plugins live in ``plugins/envs``: ``sim_arm`` (the PiCo-Sim cell, moves
                                      by IK + physics, rendered live), ``replay`` (an M2AD-layout data set's views)
- :mod:`~pico_lab.active.hard_cases`  simulator/ground-truth criteria that make a starting view hard
- :mod:`~pico_lab.active.case_search` the hard-case search every environment runs (quotas, picks, its ending)
- :mod:`~pico_lab.active.scorer`      the trained model as a function image -> (U, score, map)
- :mod:`~pico_lab.active.calibration` tau, the decision threshold and the U prior from normal validation data
- :mod:`~pico_lab.active.policy`      the policy interface (plugins live in ``plugins/policies``)
- :mod:`~pico_lab.active.loop`        the closed loop of Algorithm 1 and its two decision rules
- :mod:`~pico_lab.active.experiment`  ``task=active``'s orchestration: cases, model, calibration, policies, report

Its outputs live with the other reports: :mod:`pico_lab.reports.active_report` (tables, ``metrics.json``),
:mod:`pico_lab.reports.active_figures` (Fig. 6 (a)/(b), per-case strips) and :mod:`pico_lab.metrics.closed_loop`
(accuracy per step with Wilson intervals, paired exact McNemar tests).
"""
