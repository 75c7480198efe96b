"""formation.agents"""
