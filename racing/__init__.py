"""limitrace.racing"""
