"""Controller: the 100 Hz loop, references, SMC, gains, safety supervisor and the platformd CLI."""
