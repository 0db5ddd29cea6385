"""Descriptions the boat, the shore and the simulator share: the survey area and the boat."""
