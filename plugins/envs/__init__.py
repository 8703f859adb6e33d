"""Closed-loop environments of the active evaluation (``env`` plugins: ``env=sim_arm``, ``env=replay``).

The interface they implement is :class:`pico_lab.active.env.ActiveEnv`, as the policies of ``plugins/policies``
implement :class:`pico_lab.active.policy.Policy`."""
