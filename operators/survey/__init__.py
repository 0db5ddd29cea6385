"""Surveys from outside a mission: variables and units, file readers, import and analysis.

``oboat import`` reads sonde exports, GPS tracks, NMEA logs, fish marks and
station tables into a mission store (:mod:`.importer`); ``oboat analyze``
fits and validates the habitat model on such a store and writes maps, ROIs
and a stage-2 plan (:mod:`.analyze`). See docs/surveys.md.
"""
