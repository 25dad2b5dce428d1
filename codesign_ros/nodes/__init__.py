"""Thin rclpy nodes around the core: they translate messages to library calls and back."""
