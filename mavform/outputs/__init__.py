"""What a run leaves on disk: time series, tlogs, events, metrics.json and the figures."""
