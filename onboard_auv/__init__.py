"""The AUV half: EKF dead reckoning, keyframes, sonar CFAR and the modem sender."""
