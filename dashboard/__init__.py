"""limitrace.dashboard"""
