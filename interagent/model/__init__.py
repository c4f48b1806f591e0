"""Inter-DiT model: configuration, network, text encoders."""
