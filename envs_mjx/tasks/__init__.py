"""Task definitions (Goal2, Button2, Push2): objects, reward, cost terms, lidar channels."""
