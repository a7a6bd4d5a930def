version: v2
modules:
  - path: protos
  - path: build/proto-deps
lint:
  use:
    - STANDARD
  except:
    # Google's own AIP-151 style: methods return google.longrunning.Operation.
    - RPC_RESPONSE_STANDARD_NAME
    - RPC_REQUEST_RESPONSE_UNIQUE
    # The DESIGN names the registry service SkillRegistry.
    - SERVICE_SUFFIX
  ignore:
    - build/proto-deps
breaking:
  use:
    - FILE
  ignore:
    - build/proto-deps
