"""Demonstration data: the ``Episode`` record, the LeRobot v3.0 writer/reader and `tract demos`.

``episode.Episode`` is what the scripted expert and the teleop recorder hand over;
``lerobot.LeRobotWriter`` appends/deletes/consolidates with crash-safe transactions and
``lerobot.LeRobotDataset`` reads datasets back (docs/data.md).
"""
