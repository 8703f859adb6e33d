# UPPER BOUND: reads the ground truth of the candidates; moves to the view that best shows the defect
# (largest visible area, not washed out), or the cleanest view of a normal object.
_target_: plugins.policies.oracle.OraclePolicy
protocol: evidence
uncertainty: map
