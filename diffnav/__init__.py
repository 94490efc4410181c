"""diffnav: vision algorithms, controllers, dynamics, rollouts and tuning."""
