# The cnr image: server, simulated robots and cameras (one image, the command picks the role).
FROM python:3.11-slim
WORKDIR /app
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
COPY pyproject.toml README.md requirements.lock ./
# The pinned versions first (a layer that survives code changes), then the package itself.
RUN pip install --no-cache-dir -r requirements.lock
COPY cnr ./cnr
COPY policies ./policies
COPY maps ./maps
COPY robot_agent ./robot_agent
COPY server ./server
COPY web ./web
RUN pip install --no-cache-dir --no-deps .
ENV CNR_WEB_DIR=/app/web
EXPOSE 8000
CMD ["cnr", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
