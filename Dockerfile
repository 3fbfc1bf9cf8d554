# tract: the same install steps CI runs (.ci/env), then the dashboard on the container's port 8000.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libgl1 libgles2 libosmesa6 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/tract
COPY . .
ENV MUJOCO_GL=egl
RUN .ci/env
EXPOSE 8000 8080
CMD [".venv/bin/tract", "serve", "--host", "0.0.0.0"]
