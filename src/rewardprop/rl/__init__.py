"""Offline RL on filled datasets: training, the one evaluation loop, the UDS batches.

d3rlpy is imported only inside this package (`adapter`, `sampling`, `training`), and only
when a function that needs it runs.
"""
