"""The Baxter side: Pinocchio model, retargeting and IK, time scaling, pybullet simulation. No torch, no ROS."""
