"""workbench: the command line and the viser browser app; drives shapes and dem, holds no physics."""
