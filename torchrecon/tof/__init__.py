"""torchrecon.tof"""
