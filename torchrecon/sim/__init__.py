"""torchrecon.sim"""
