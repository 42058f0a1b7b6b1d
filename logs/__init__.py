"""MCAP logs with ROS 2 messages: typed in-memory streams, writer, reader, topic mapping."""
