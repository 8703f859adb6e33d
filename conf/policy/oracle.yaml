# UPPER BOUND: peeks at every candidate and moves to the true minimum of U.
_target_: plugins.policies.oracle.OraclePolicy
