"""Device drivers: messages -> timestamped samples in SI units."""
