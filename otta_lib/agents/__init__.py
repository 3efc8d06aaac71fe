"""Agents: PPO (stable-baselines3) now; exploration methods, WorldCloner, Dreamer and CBWM with their chapters."""
