"""torchrecon.devices"""
