"""A plug-in package for sdff-hil: the P-type ILC learner ``ptype`` and the sink ``jsonl``."""
