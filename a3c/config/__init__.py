"""What a run is: the config schema, flat settings, the algorithm records, the presets (data
files) and the resolution of defaults < preset < file < flags. Imports neither torch nor zmq."""
