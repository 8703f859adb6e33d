# Beyond the paper: next-best-view for the surface not yet seen under reliable light; stops on positive
# evidence (a view above the threshold) or a covered surface; decides by the maximum score visited.
_target_: plugins.policies.evidence_seeking.EvidenceSeekingPolicy
min_gain: 1            # surface elements a move must be expected to add
protocol: evidence
uncertainty: map
