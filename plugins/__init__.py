"""Built-in plugins, each loaded through its own `regime` entry point like a third-party one."""
