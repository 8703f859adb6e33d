# UPPER BOUND, the score oracle: reads the case's label and the pre-scanned score of every candidate pose
# (each reached by the loop's own move from the start); moves to the highest-scoring one of a defective object,
# the lowest-scoring one of a normal object, and decides there (protocol "oracle").
_target_: plugins.policies.oracle.OraclePolicy
uncertainty: map         # the U recorded with its views (the oracle does not read it)
