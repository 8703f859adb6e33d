# Never moves: decides at the starting view (every static method's setting).
_target_: plugins.policies.passive.PassivePolicy
