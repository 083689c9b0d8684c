"""Object trackers: mean-shift + Kalman with fixed ROIs, and jAER's cluster tracker.

Both turn filtered packets into :class:`~evsort.inspection.objects.ObjectSample`
records (motion-compensated ROI events, cropped frames, the track) through the
shared :class:`~evsort.plugins.tracking.samples.ObjectBuilder`.
"""
