"""Developer tools the runtime never imports."""
