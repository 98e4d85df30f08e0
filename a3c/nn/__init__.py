"""The models (encoder x optional LSTM core x heads), action heads, running normalization and
the flat parameter vector every process shares."""
