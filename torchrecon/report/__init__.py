"""torchrecon.report"""
