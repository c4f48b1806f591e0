"""Interaction tracking: batched environments, the interaction-graph reward, PPO, data collection."""
