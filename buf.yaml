version: v2
modules:
  - path: protos
  - path: build/proto-deps
lint:
  use:
    - STANDARD
    # Every element of the API says what it means (its units, its default): issue 14.
    - COMMENT_ENUM
    - COMMENT_ENUM_VALUE
    - COMMENT_FIELD
    - COMMENT_MESSAGE
    - COMMENT_ONEOF
    - COMMENT_RPC
    - COMMENT_SERVICE
  except:
    # Google's own AIP-151 style: methods return google.longrunning.Operation.
    - RPC_RESPONSE_STANDARD_NAME
    - RPC_REQUEST_RESPONSE_UNIQUE
    # The DESIGN names the registry service SkillRegistry.
    - SERVICE_SUFFIX
  ignore:
    - build/proto-deps
  ignore_only:
    # The example skill servers' messages (basic.proto, robot.proto) are not the API.
    COMMENT_ENUM: [protos/btexec/examples]
    COMMENT_ENUM_VALUE: [protos/btexec/examples]
    COMMENT_FIELD: [protos/btexec/examples]
    COMMENT_MESSAGE: [protos/btexec/examples]
    COMMENT_ONEOF: [protos/btexec/examples]
    COMMENT_RPC: [protos/btexec/examples]
    COMMENT_SERVICE: [protos/btexec/examples]
breaking:
  use:
    - FILE
  ignore:
    - build/proto-deps
