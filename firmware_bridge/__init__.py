"""firmware-bridge: a hardware-in-the-loop navigation bridge for a Pioneer-II robot.

Drivers for the Pioneer P2OS serial protocol, the CMPS03 I2C compass and a CRS03
rate gyro read through an ADC, swappable real or emulated transports, and an
indirect feedback Kalman filter (IKF) on a fixed-rate scheduler.
"""

__version__ = "0.1.0"
