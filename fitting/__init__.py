"""Fitting and calibration for cyclerail (imported as ``cyclerail.fitting``)."""
