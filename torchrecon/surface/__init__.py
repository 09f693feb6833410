"""torchrecon.surface"""
