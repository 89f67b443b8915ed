"""Hardware abstraction layer: board wire protocol, transports, and the Backend interface."""
