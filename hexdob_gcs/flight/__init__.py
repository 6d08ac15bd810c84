"""The flight layer: what the app does with a vehicle, and what the vehicle does without it."""
