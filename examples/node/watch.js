#!/usr/bin/env node
// Creates, starts and watches a btexec operation from Node.js, with nothing but the
// .proto files (no generated code): the proof that the API is language-neutral.
//
//   npm ci && node watch.js [HOST:PORT]
//
// The address defaults to $BTEXEC_ADDRESS or 127.0.0.1:50051. The .proto files are read
// from $BTEXEC_PROTOS (default ../../protos) and the googleapis ones they import
// (google/longrunning, google/rpc, google/api) from $BTEXEC_PROTO_DEPS (default
// ../../build/proto-deps, written by `python protos/generate.py`). Exit status 0 when the
// operation succeeds, 1 when it fails, 2 on any other error.
//
// TLS and tokens, with the same environment variables as the btexec CLI:
//   BTEXEC_CA_CERT=var/dev/ca.pem BTEXEC_TOKEN=<an operator token> node watch.js localhost:50051
// BTEXEC_CA_CERT turns TLS on, trusting that CA (BTEXEC_CLIENT_CERT and BTEXEC_CLIENT_KEY add a
// client certificate); BTEXEC_TOKEN is sent as `authorization: Bearer TOKEN` on every call,
// only over TLS or to a loopback address.
'use strict';

const fs = require('node:fs');
const path = require('node:path');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');

const HERE = __dirname;
const PROTOS = process.env.BTEXEC_PROTOS || path.join(HERE, '..', '..', 'protos');
const PROTO_DEPS = process.env.BTEXEC_PROTO_DEPS || path.join(HERE, '..', '..', 'build', 'proto-deps');
const ADDRESS = process.argv[2] || process.env.BTEXEC_ADDRESS || '127.0.0.1:50051';
const DEADLINE_MS = 10000;

const definition = protoLoader.loadSync(
  ['btexec/v1/executive.proto', 'btexec/v1/blackboard.proto', 'btexec/v1/skill.proto'],
  {
    includeDirs: [PROTOS, PROTO_DEPS], // google/protobuf/* are bundled with proto-loader
    keepCase: true, // field names as in the .proto (tree_id, not treeId)
    longs: String, // uint64 sequence numbers as strings, like protobuf JSON
    enums: String, // enum values by name
    defaults: false,
    oneofs: true, // a virtual field names the set member of each oneof
  },
);
const v1 = grpc.loadPackageDefinition(definition).btexec.v1;
const LOOPBACK = /^(localhost|127\.\d+\.\d+\.\d+|\[::1\]):\d+$/;

function channelCredentials() {
  const ca = process.env.BTEXEC_CA_CERT;
  if (!ca) {
    if (process.env.BTEXEC_TOKEN && !LOOPBACK.test(ADDRESS)) {
      throw new Error(
        `a token is sent only over TLS or to loopback, and ${ADDRESS} is neither: set BTEXEC_CA_CERT`,
      );
    }
    return grpc.credentials.createInsecure();
  }
  const cert = process.env.BTEXEC_CLIENT_CERT;
  const key = process.env.BTEXEC_CLIENT_KEY;
  return grpc.credentials.createSsl(
    fs.readFileSync(ca),
    key ? fs.readFileSync(key) : null,
    cert ? fs.readFileSync(cert) : null,
  );
}

// The token rides on each call's metadata (never printed).
const metadata = new grpc.Metadata();
if (process.env.BTEXEC_TOKEN) {
  metadata.add('authorization', `Bearer ${process.env.BTEXEC_TOKEN}`);
}
let credentials;
try {
  credentials = channelCredentials();
} catch (error) {
  console.error(`watch.js: ${error.message}`);
  process.exit(2);
}
const executive = new v1.ExecutiveService(ADDRESS, credentials);
const blackboard = new v1.BlackboardService(ADDRESS, credentials);
const registry = new v1.SkillRegistry(ADDRESS, credentials);

// Parameters are set by CEL assignments, so the tree needs no packed Any messages.
const TREE = {
  name: 'hello from node',
  root: {
    id: 1,
    name: 'main',
    sequence: {
      children: [
        {
          id: 2,
          name: 'say hello',
          task: {
            call_behavior: {
              skill_id: 'echo',
              assignments: [
                { parameter_path: 'text', cel_expression: "'hello from node'" },
                { parameter_path: 'number', cel_expression: '42.0' },
              ],
              return_value_name: 'greeting',
            },
          },
        },
        {
          id: 3,
          name: 'nap',
          task: {
            call_behavior: {
              skill_id: 'sleep',
              assignments: [{ parameter_path: 'seconds', cel_expression: 'greeting.number / 140.0' }],
              return_value_name: 'nap',
            },
          },
        },
      ],
    },
  },
};

function call(client, method, request) {
  const deadline = new Date(Date.now() + DEADLINE_MS);
  return new Promise((resolve, reject) => {
    client[method](request, metadata, { deadline }, (error, response) => {
      if (error) {
        reject(new Error(`${method}: ${grpc.status[error.code]}: ${error.details}`));
      } else {
        resolve(response);
      }
    });
  });
}

function watch(name, onEvent) {
  return new Promise((resolve, reject) => {
    const stream = executive.WatchOperation({ name, after_sequence: 0 }, metadata);
    stream.on('data', onEvent);
    stream.on('end', resolve);
    stream.on('error', (error) =>
      reject(new Error(`WatchOperation: ${grpc.status[error.code]}: ${error.details}`)),
    );
  });
}

function short(state) {
  return String(state).replace(/^(NODE|OPERATION)_STATE_/, '');
}

async function main() {
  const { skills } = await call(registry, 'ListSkills', {});
  console.log(`executive ${ADDRESS}: ${skills.length} skills (${skills.map((s) => s.id).join(', ')})`);

  const created = await call(executive, 'CreateOperation', { behavior_tree: TREE });
  console.log(`created ${created.name}`);
  await call(executive, 'StartOperation', { name: created.name });

  let last = null;
  await watch(created.name, (event) => {
    if (event.operation_state) {
      last = short(event.operation_state);
      console.log(`event ${event.sequence} operation ${last}`);
    } else if (event.blackboard) {
      const write = event.blackboard;
      const type = write.value ? ` (${write.value.type_url.split('/').pop()})` : '';
      const what = write.deleted ? 'deleted' : `written${type}`;
      console.log(`event ${event.sequence} blackboard ${write.key} ${what}`);
    } else {
      const reason = event.failure_message ? ` (${event.failure_message})` : '';
      console.log(
        `event ${event.sequence} node ${event.node_id} '${event.node_name}' ` +
          `${short(event.old_state)} -> ${short(event.new_state)}${reason}`,
      );
    }
  });

  const done = await call(executive, 'GetOperation', { name: created.name });
  // CEL over the blackboard answers with a google.protobuf.Value: no Any to unpack.
  const evaluated = await call(blackboard, 'Evaluate', {
    operation: created.name,
    cel_expression: 'greeting.text',
  });
  // (proto-loader's bundled well-known types keep camelCase names: value.kind says which.)
  const text = evaluated.value[evaluated.value.kind];
  console.log(`blackboard greeting.text = ${JSON.stringify(text)} (${evaluated.cel_type})`);
  if (done.result === 'error') {
    console.log(`result ${created.name} ${last}: ${done.error.message}`);
    return 1;
  }
  console.log(`result ${created.name} ${last}`);
  return last === 'SUCCEEDED' ? 0 : 1;
}

main()
  .then((status) => {
    process.exitCode = status;
  })
  .catch((error) => {
    console.error(`watch.js: ${error.message}`);
    process.exitCode = 2;
  })
  .finally(() => {
    executive.close();
    blackboard.close();
    registry.close();
  });
