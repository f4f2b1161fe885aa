"""
Output-feedback tracking and stabilization of a unicycle robot (Do, Jiang and Pan, 2004).

Pure Python/numpy/scipy: nothing here imports rclpy.
"""
