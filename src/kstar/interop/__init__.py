"""Other people's data: LeRobotDataset (v3.0, v2.1) export and import, ACT/ALOHA HDF5 import (``docs/interop.md``).

``features`` maps a store's arrays onto LeRobot features; ``export`` writes a dataset, ``sources`` reads one
(or ACT HDF5), ``importer`` turns what it read into a store for a robot; ``parquet``, ``video`` and ``stats``
write and read LeRobot's frame tables, MP4s and feature statistics.
"""
