"""Files the program reads and writes: calibrations, settings, atomic writes."""
