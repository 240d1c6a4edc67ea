"""Datasets: the `Transitions` record, readers and writers, and reward masking."""

from rewardprop.data.io import Location, parse_location, read_dataset, write_dataset
from rewardprop.data.transitions import Transitions

__all__ = ["Location", "Transitions", "parse_location", "read_dataset", "write_dataset"]
