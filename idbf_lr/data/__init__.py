"""Safe demonstrations as LeRobotDataset episodes: collection and hub transfer."""
