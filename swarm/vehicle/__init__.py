"""Vehicle link: the ``VehicleLink`` port, pymavlink and MAVSDK backends."""
