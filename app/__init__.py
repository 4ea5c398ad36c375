"""trajpred: intention-aware trajectory prediction. `app.core` is the numpy-only shared core."""
