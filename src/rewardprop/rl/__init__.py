"""Offline RL on filled datasets. `adapter` is the only module that imports d3rlpy."""
