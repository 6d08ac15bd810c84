"""Vehicle links: one async interface, pymavlink and MAVSDK backends."""
