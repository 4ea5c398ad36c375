"""The numeric core shared by training and serving: numpy only, no torch, no web framework."""
