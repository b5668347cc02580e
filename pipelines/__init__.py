"""The estimators and the simulator. Pure computation: no file I/O, no printing, no CLI."""
