"""torchrecon.capture"""
