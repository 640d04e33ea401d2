"""The simulator and the vehicle-service loop run together: lockstep, the test bench, `vtrack demo`,
`vtrack bench` and its suite. It imports both sim/ and bridge/; neither imports it."""
