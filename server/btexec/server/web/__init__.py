"""`btexec web`: the on-prem frontend, a separate process that is a gRPC client of the executive.

It imports the generated API, the client's credentials and the command line's tree model only;
never the interpreter, so it can run beside the executive or on another machine.
"""
