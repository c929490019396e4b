"""The bandit policy: training (paper protocol and online), evaluation against
baselines with a report, and next-best-view prediction."""
