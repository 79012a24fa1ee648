"""graphpose/model"""
