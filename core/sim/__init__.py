"""The virtual lab (SIMULATED): the rig and a swaying subject rendered by two simulated webcams with known
geometry. The pipeline never imports it."""
